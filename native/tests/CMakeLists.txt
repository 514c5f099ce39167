find_package(GTest REQUIRED)
add_executable(kagemusha_tests
  test_hash.cpp
  test_camera.cpp
  test_video_source.cpp
  test_take.cpp
  test_silhouette.cpp
  test_body_model.cpp
  test_initial_pose.cpp
  test_tracking.cpp
  test_body_mesh.cpp
  test_surface_fit.cpp
  test_texture.cpp
  test_physics.cpp
  test_keypoints.cpp
)
target_link_libraries(kagemusha_tests PRIVATE kagemusha_core GTest::gtest GTest::gtest_main)
target_compile_options(kagemusha_tests PRIVATE ${KAGEMUSHA_WARNINGS})
target_compile_definitions(kagemusha_tests PRIVATE
  KAGEMUSHA_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
include(GoogleTest)
gtest_discover_tests(kagemusha_tests DISCOVERY_TIMEOUT 60)
