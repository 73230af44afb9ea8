# The compiled fast path (anymal_lqr._native), built by scikit-build-core from pyproject.toml.
cmake_minimum_required(VERSION 3.18...3.31)
project(anymal_lqr_native LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.11 COMPONENTS Interpreter Development.Module REQUIRED)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE nanobind_ROOT)
find_package(nanobind CONFIG REQUIRED)

# Pinocchio, Boost, proxsuite and Eigen headers come from the pin, proxsuite and cmeel-eigen wheels (cmeel.prefix/include on sys.path).
execute_process(
  COMMAND "${Python_EXECUTABLE}" "${CMAKE_CURRENT_SOURCE_DIR}/find_headers.py"
  OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE ANYMAL_HEADER_DIRS RESULT_VARIABLE found_headers)
if(NOT found_headers EQUAL 0)
  message(FATAL_ERROR "Pinocchio, proxsuite or Eigen headers not found: install the pin, proxsuite and cmeel-eigen wheels")
endif()
message(STATUS "anymal_lqr native: header directories ${ANYMAL_HEADER_DIRS}")

nanobind_add_module(_native NB_STATIC bindings.cpp robot.cpp contact_dynamics.cpp linearization.cpp riccati.cpp
  leg_acceleration.cpp footstep_mpc.cpp footstep_plan.cpp constraint_qp.cpp
  references.cpp state_estimator.cpp)
target_include_directories(_native SYSTEM PRIVATE ${ANYMAL_HEADER_DIRS})
# Pinocchio header-only (no libpinocchio linked); its joint variant needs the larger Boost.MPL limits.
target_compile_definitions(_native PRIVATE
  BOOST_MPL_LIMIT_LIST_SIZE=30 BOOST_MPL_LIMIT_VECTOR_SIZE=30 BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS
  BOOST_FUSION_INVOKE_MAX_ARITY=12 EIGEN_MPL2_ONLY)
target_compile_options(_native PRIVATE -O3)
install(TARGETS _native LIBRARY DESTINATION anymal_lqr)
