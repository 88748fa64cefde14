# A controller project outside the e3grasp tree: only find_package(e3grasp_client).
cmake_minimum_required(VERSION 3.16)
project(e3grasp_consumer LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 17)
find_package(e3grasp_client 0.1 REQUIRED)
add_executable(controller main.cpp)
target_link_libraries(controller PRIVATE e3grasp::client)
