# e3grasp C++ thin client: a library over the system gRPC / protobuf, its example programs and tests.
#
#   cmake -S clients/cpp -B clients/cpp/build && cmake --build clients/cpp/build -j2
#   ctest --test-dir clients/cpp/build --output-on-failure     # starts real `e3grasp serve` processes
#   cmake --install clients/cpp/build --prefix /opt/e3grasp    # find_package(e3grasp_client) / pkg-config
#
# C++ is generated from protos/e3grasp/v1/grasp.proto at build time; nothing generated is committed.
cmake_minimum_required(VERSION 3.16)
project(e3grasp_client VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(BUILD_SHARED_LIBS "Build the client as a shared library" ON)
option(E3GRASP_BUILD_EXAMPLES "Build e3grasp_probe and e3grasp_detect (need libpng)" ON)
option(E3GRASP_BUILD_TESTS "Build the tests and the benchmark" ON)
set(E3GRASP_PROTO_DIR "${CMAKE_CURRENT_SOURCE_DIR}/../../protos" CACHE PATH "Folder holding e3grasp/v1/grasp.proto")
get_filename_component(E3GRASP_REPO "${CMAKE_CURRENT_SOURCE_DIR}/../.." ABSOLUTE)
set(E3GRASP_PYTHON "${E3GRASP_REPO}/.venv/bin/python" CACHE FILEPATH "Python with the e3grasp service (tests)")

include(GNUInstallDirs)
include(CMakePackageConfigHelpers)

find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)
find_program(E3GRASP_GRPC_CPP_PLUGIN grpc_cpp_plugin REQUIRED)

# ---------------------------------------------------------------- generated code
set(PROTO_FILE "${E3GRASP_PROTO_DIR}/e3grasp/v1/grasp.proto")
set(GEN_DIR "${CMAKE_CURRENT_BINARY_DIR}/gen")
set(GEN_SOURCES "${GEN_DIR}/e3grasp/v1/grasp.pb.cc" "${GEN_DIR}/e3grasp/v1/grasp.grpc.pb.cc")
set(GEN_HEADERS "${GEN_DIR}/e3grasp/v1/grasp.pb.h" "${GEN_DIR}/e3grasp/v1/grasp.grpc.pb.h")
file(MAKE_DIRECTORY "${GEN_DIR}")
add_custom_command(
  OUTPUT ${GEN_SOURCES} ${GEN_HEADERS}
  COMMAND protobuf::protoc
    --cpp_out "${GEN_DIR}" --grpc_out "${GEN_DIR}" "--plugin=protoc-gen-grpc=${E3GRASP_GRPC_CPP_PLUGIN}"
    -I "${E3GRASP_PROTO_DIR}" "${PROTO_FILE}"
  DEPENDS "${PROTO_FILE}"
  COMMENT "protoc: C++ and gRPC stubs from e3grasp/v1/grasp.proto"
  VERBATIM)

# Tracking fields (issue 16) are used when the proto has them: reconfigure when the proto changes.
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS "${PROTO_FILE}")
file(READ "${PROTO_FILE}" _proto_text)
string(REGEX MATCH "[ \t]track_id[ \t]*=" _has_track_id "${_proto_text}")
string(REGEX MATCH "[ \t]age[ \t]*=" _has_age "${_proto_text}")
string(REGEX MATCH "bool[ \t]+track[ \t]*=" _has_track_option "${_proto_text}")
if(_has_track_id AND _has_age)
  set(E3GRASP_PROTO_HAS_TRACKING 1)
else()
  set(E3GRASP_PROTO_HAS_TRACKING 0)
  message(STATUS "e3grasp: grasp.proto has no Grasp.track_id/age yet; Grasp::track_id and age stay 0")
endif()
if(_has_track_option)
  set(E3GRASP_PROTO_HAS_TRACK_OPTION 1)
else()
  set(E3GRASP_PROTO_HAS_TRACK_OPTION 0)
endif()
configure_file(cmake/config.hpp.in "${CMAKE_CURRENT_BINARY_DIR}/include/e3grasp/config.hpp" @ONLY)

# ---------------------------------------------------------------- library
add_library(e3grasp_client src/client.cpp src/stream.cpp src/wire.cpp ${GEN_SOURCES})
add_library(e3grasp::client ALIAS e3grasp_client)
target_include_directories(e3grasp_client
  PUBLIC
    "$<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>"
    "$<BUILD_INTERFACE:${CMAKE_CURRENT_BINARY_DIR}/include>"
    "$<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>"
  PRIVATE "${GEN_DIR}" "${CMAKE_CURRENT_SOURCE_DIR}/src")
target_link_libraries(e3grasp_client PRIVATE gRPC::grpc++ protobuf::libprotobuf)
target_compile_options(e3grasp_client PRIVATE -Wall -Wextra)
set_target_properties(e3grasp_client PROPERTIES
  VERSION ${PROJECT_VERSION} SOVERSION ${PROJECT_VERSION_MAJOR} EXPORT_NAME client)

# ---------------------------------------------------------------- install + package
install(TARGETS e3grasp_client EXPORT e3grasp_clientTargets
  LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
  ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
  RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR}
  INCLUDES DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(FILES include/e3grasp/client.hpp include/e3grasp/status.hpp include/e3grasp/types.hpp
  "${CMAKE_CURRENT_BINARY_DIR}/include/e3grasp/config.hpp"
  DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/e3grasp)
set(CONFIG_DIR ${CMAKE_INSTALL_LIBDIR}/cmake/e3grasp_client)
install(EXPORT e3grasp_clientTargets NAMESPACE e3grasp:: DESTINATION ${CONFIG_DIR})
configure_package_config_file(cmake/e3grasp_clientConfig.cmake.in
  "${CMAKE_CURRENT_BINARY_DIR}/e3grasp_clientConfig.cmake" INSTALL_DESTINATION ${CONFIG_DIR})
write_basic_package_version_file("${CMAKE_CURRENT_BINARY_DIR}/e3grasp_clientConfigVersion.cmake"
  COMPATIBILITY SameMinorVersion)
install(FILES "${CMAKE_CURRENT_BINARY_DIR}/e3grasp_clientConfig.cmake"
  "${CMAKE_CURRENT_BINARY_DIR}/e3grasp_clientConfigVersion.cmake" DESTINATION ${CONFIG_DIR})
# pkg-config paths relative to ${prefix}, so the file stays right under `cmake --install --prefix P`.
set(E3GRASP_PC_LIBDIR "\${prefix}/${CMAKE_INSTALL_LIBDIR}")
set(E3GRASP_PC_INCLUDEDIR "\${prefix}/${CMAKE_INSTALL_INCLUDEDIR}")
configure_file(cmake/e3grasp_client.pc.in "${CMAKE_CURRENT_BINARY_DIR}/e3grasp_client.pc.gen" @ONLY)
file(READ "${CMAKE_CURRENT_BINARY_DIR}/e3grasp_client.pc.gen" _pc)
string(REPLACE "prefix=${CMAKE_INSTALL_PREFIX}" "prefix=\${pcfiledir}/../.." _pc "${_pc}")
file(WRITE "${CMAKE_CURRENT_BINARY_DIR}/e3grasp_client.pc" "${_pc}")
install(FILES "${CMAKE_CURRENT_BINARY_DIR}/e3grasp_client.pc" DESTINATION ${CMAKE_INSTALL_LIBDIR}/pkgconfig)

# ---------------------------------------------------------------- examples
if(E3GRASP_BUILD_EXAMPLES OR E3GRASP_BUILD_TESTS)  # the tests read the sample PNGs with it too
  find_package(PNG REQUIRED)
  add_library(e3grasp_examples_png STATIC examples/png_io.cpp)
  target_include_directories(e3grasp_examples_png PUBLIC examples)
  target_link_libraries(e3grasp_examples_png PUBLIC PNG::PNG e3grasp::client)
endif()
if(E3GRASP_BUILD_EXAMPLES)
  foreach(tool e3grasp_probe e3grasp_detect)
    add_executable(${tool} examples/${tool}.cpp)
    target_link_libraries(${tool} PRIVATE e3grasp::client e3grasp_examples_png)
  endforeach()
  install(TARGETS e3grasp_probe e3grasp_detect RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
endif()

# ---------------------------------------------------------------- tests + benchmark
if(E3GRASP_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
  add_executable(e3grasp_bench bench/bench_client.cpp)
  target_include_directories(e3grasp_bench PRIVATE "${GEN_DIR}" "${CMAKE_CURRENT_SOURCE_DIR}/src")
  target_link_libraries(e3grasp_bench PRIVATE e3grasp::client gRPC::grpc++ protobuf::libprotobuf)
endif()
