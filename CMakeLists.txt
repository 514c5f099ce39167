# kagemusha: native C++ core, its tests and the Python binding that Blender loads.
cmake_minimum_required(VERSION 3.22)
project(kagemusha VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(KAGEMUSHA_BUILD_TESTS "Build the GoogleTest suite" ON)
option(KAGEMUSHA_BUILD_PYTHON "Build the pybind11 module kagemusha_native" ON)
option(KAGEMUSHA_WERROR "Treat compiler warnings as errors" ON)

# Blender on Debian embeds the system interpreter; the module must match its ABI,
# not whatever python3 comes first on PATH (pyenv, conda...).
set(KAGEMUSHA_PYTHON "/usr/bin/python3" CACHE FILEPATH "Python the module is built for")

find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs videoio objdetect calib3d video dnn photo)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(nlohmann_json 3 REQUIRED)
find_package(OpenEXR REQUIRED)
find_package(mujoco 2.2 REQUIRED)
# FFmpeg's own libraries (the ones OpenCV's video reader runs on), used directly
# only where OpenCV cannot say what to decode: the fast background sampler.
find_package(ZLIB REQUIRED)  # mask PNGs are deflated directly
find_package(PkgConfig REQUIRED)
pkg_check_modules(LIBAV REQUIRED IMPORTED_TARGET libavformat libavcodec libavutil libswscale)
# Debian's libmujoco-dev 2.2.2 lists /usr/include/libqhull_r/ as an include
# directory without shipping it, and CMake refuses imported targets that name
# missing paths; the MuJoCo headers themselves live in /usr/include/mujoco.
get_target_property(_mujoco_includes mujoco::mujoco INTERFACE_INCLUDE_DIRECTORIES)
list(FILTER _mujoco_includes EXCLUDE REGEX "libqhull_r")
set_target_properties(mujoco::mujoco PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_mujoco_includes}")

if(KAGEMUSHA_BUILD_TESTS)
  enable_testing()
endif()
add_subdirectory(native)

message(STATUS "kagemusha ${PROJECT_VERSION}: OpenCV ${OpenCV_VERSION}, Eigen ${Eigen3_VERSION}, OpenEXR ${OpenEXR_VERSION}")
