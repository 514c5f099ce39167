# The thin binding: conversions and GIL handling only, no algorithms.
set(PYBIND11_FINDPYTHON ON)
set(Python_EXECUTABLE ${KAGEMUSHA_PYTHON})
find_package(Python 3.11 EXACT REQUIRED COMPONENTS Interpreter Development.Module)
find_package(pybind11 2.6 CONFIG REQUIRED)

pybind11_add_module(kagemusha_native MODULE module.cpp conversions.cpp bind_initialise.cpp bind_track.cpp bind_motion.cpp)
target_link_libraries(kagemusha_native PRIVATE kagemusha_core)
target_compile_options(kagemusha_native PRIVATE ${KAGEMUSHA_WARNINGS})
target_compile_definitions(kagemusha_native PRIVATE
  KAGEMUSHA_PYBIND11_VERSION="${pybind11_VERSION}"
  KAGEMUSHA_OPENCV_VERSION="${OpenCV_VERSION}"
  KAGEMUSHA_EIGEN_VERSION="${Eigen3_VERSION}"
  KAGEMUSHA_OPENEXR_VERSION="${OpenEXR_VERSION}")
# Put the module where tests, the CLI and the add-on look for a source build.
set_target_properties(kagemusha_native PROPERTIES
  LIBRARY_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/python)
install(TARGETS kagemusha_native LIBRARY DESTINATION .)
