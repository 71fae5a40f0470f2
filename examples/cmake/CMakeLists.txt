# examples/c/detect.c and examples/cpp/detect.cpp built against an installed anchordist
# (capi/install.sh --prefix P), found by find_package; CI builds it (.ci/cpackage):
#   cmake -S examples/cmake -B build -DCMAKE_PREFIX_PATH=P && cmake --build build
cmake_minimum_required(VERSION 3.16)
project(anchordist_examples C CXX)

find_package(anchordist 0.1 REQUIRED)

add_executable(detect-c ../c/detect.c)
set_target_properties(detect-c PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON)
target_link_libraries(detect-c PRIVATE anchordist::anchordist)

add_executable(detect-c-static ../c/detect.c)
set_target_properties(detect-c-static PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON)
target_link_libraries(detect-c-static PRIVATE anchordist::anchordist_static)

add_executable(detect-cpp ../cpp/detect.cpp)
set_target_properties(detect-cpp PROPERTIES CXX_STANDARD 17 CXX_STANDARD_REQUIRED ON)
target_link_libraries(detect-cpp PRIVATE anchordist::anchordist)

foreach(t detect-c detect-c-static detect-cpp)
  target_compile_options(${t} PRIVATE -Wall -Wextra -Werror)
endforeach()
