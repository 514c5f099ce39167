# The pure C++ library: algorithms on Eigen/OpenCV types, plus the I/O modules
# (video, calibration, take) kept apart from them.
set(KAGEMUSHA_WARNINGS -Wall -Wextra -Wpedantic -Wshadow -Wnon-virtual-dtor -Woverloaded-virtual)
if(KAGEMUSHA_WERROR)
  list(APPEND KAGEMUSHA_WARNINGS -Werror)
endif()

configure_file(include/kagemusha/version.h.in
               ${CMAKE_CURRENT_BINARY_DIR}/generated/kagemusha/version.h @ONLY)

add_library(kagemusha_core STATIC
  src/util/errors.cpp
  src/util/hash.cpp
  src/util/atomic_file.cpp
  src/util/json_fields.cpp
  src/util/model_files.cpp
  src/acquire/video_source.cpp
  src/acquire/camera.cpp
  src/acquire/calibration_io.cpp
  src/acquire/reference_frame_sampler.cpp
  src/acquire/decoded_frame_reader.cpp
  src/silhouette/background_model.cpp
  src/silhouette/foreground.cpp
  src/silhouette/person_region.cpp
  src/silhouette/silhouette_extractor.cpp
  src/silhouette/matte_import.cpp
  src/silhouette/contact_sheet.cpp
  src/silhouette/segmenter.cpp
  src/silhouette/person_check.cpp
  src/keypoints/body_keypoints.cpp
  src/keypoints/keypoint_detector.cpp
  src/take/take.cpp
  src/take/take_io.cpp
  src/take/pose_json.cpp
  src/take/mesh_io.cpp
  src/pipeline/silhouette_job.cpp
  src/pipeline/initial_pose_job.cpp
  src/pipeline/take_update.cpp
  src/pipeline/floor.cpp
  src/pipeline/tracking_job.cpp
  src/pipeline/texture_job.cpp
  src/pipeline/keypoint_job.cpp
  src/track/flow_tracker.cpp
  src/track/shape_refinement.cpp
  src/track/surface_fit.cpp
  src/texture/room_plate.cpp
  src/texture/texture_atlas.cpp
  src/model/body_model.cpp
  src/model/joint_fit.cpp
  src/model/body_mesh.cpp
  src/model/rasterizer.cpp
  src/model/pose_prior.cpp
  src/initialise/silhouette_database.cpp
  src/initialise/centre_lines.cpp
  src/initialise/part_ekf.cpp
  src/initialise/initial_pose.cpp
  src/motion/physics.cpp
)
target_include_directories(kagemusha_core PUBLIC
  ${CMAKE_CURRENT_SOURCE_DIR}/include
  ${CMAKE_CURRENT_BINARY_DIR}/generated)
target_link_libraries(kagemusha_core PUBLIC
  Eigen3::Eigen ${OpenCV_LIBS} nlohmann_json::nlohmann_json OpenEXR::OpenEXR mujoco::mujoco)
target_link_libraries(kagemusha_core PRIVATE PkgConfig::LIBAV ZLIB::ZLIB)
target_compile_options(kagemusha_core PRIVATE ${KAGEMUSHA_WARNINGS})
target_compile_definitions(kagemusha_core PUBLIC EIGEN_MPL2_ONLY)

if(KAGEMUSHA_BUILD_TESTS)
  add_subdirectory(tests)
endif()

if(KAGEMUSHA_BUILD_PYTHON)
  add_subdirectory(python)
endif()
