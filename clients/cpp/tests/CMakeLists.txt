# ctest: real `e3grasp serve` processes (serve_fixture.py, a ctest fixture) and the C++ client.
set(STATE "${CMAKE_CURRENT_BINARY_DIR}/servers")

add_executable(e3grasp_client_tests client_tests.cpp)
target_link_libraries(e3grasp_client_tests PRIVATE e3grasp::client e3grasp_examples_png)

add_test(NAME servers_start
  COMMAND "${E3GRASP_PYTHON}" "${CMAKE_CURRENT_SOURCE_DIR}/serve_fixture.py" start --state "${STATE}")
set_tests_properties(servers_start PROPERTIES FIXTURES_SETUP e3grasp_servers TIMEOUT 240)
add_test(NAME servers_stop
  COMMAND "${E3GRASP_PYTHON}" "${CMAKE_CURRENT_SOURCE_DIR}/serve_fixture.py" stop --state "${STATE}")
set_tests_properties(servers_stop PROPERTIES FIXTURES_CLEANUP e3grasp_servers TIMEOUT 60)

# No server needed.
foreach(case bad_input server_down)
  add_test(NAME ${case} COMMAND e3grasp_client_tests ${case})
  set_tests_properties(${case} PROPERTIES TIMEOUT 30)
endforeach()

foreach(case parity padded_stride server_side_invalid health deadline secure stream_latest_wins tracking
             overload)
  add_test(NAME ${case} COMMAND e3grasp_client_tests ${case} "${STATE}")
  set_tests_properties(${case} PROPERTIES FIXTURES_REQUIRED e3grasp_servers TIMEOUT 60)
endforeach()
set_tests_properties(tracking PROPERTIES SKIP_RETURN_CODE 77)

# A program outside the repo (the README's controller snippet) built against the installed package,
# through find_package and through pkg-config, then run against the plain server.
add_test(NAME installed_package
  COMMAND sh "${CMAKE_CURRENT_SOURCE_DIR}/consumer_test.sh" "${CMAKE_BINARY_DIR}"
          "${CMAKE_SOURCE_DIR}/README.md" "${CMAKE_CURRENT_SOURCE_DIR}/consumer" "${STATE}")
set_tests_properties(installed_package PROPERTIES FIXTURES_REQUIRED e3grasp_servers TIMEOUT 180)
