# A C++ safe actor-critic that trains on SafeBench tasks through `safebench serve` (dm_env_rpc over gRPC).
#
#   cmake -S clients/cpp -B build -DPython3_EXECUTABLE=/path/to/python-with-dm-env-rpc
#   cmake --build build -j2
#
# The protocol's C++ sources are generated at build time from the descriptors inside the installed
# dm-env-rpc Python package (gen_descriptor.py), with Debian's protoc and grpc_cpp_plugin.
cmake_minimum_required(VERSION 3.16)
project(safebench_cpp_client LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python3 REQUIRED COMPONENTS Interpreter)
find_package(PkgConfig REQUIRED)
pkg_check_modules(GRPC REQUIRED IMPORTED_TARGET grpc++ protobuf)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_program(PROTOC protoc REQUIRED)
find_program(GRPC_CPP_PLUGIN grpc_cpp_plugin REQUIRED)

set(GEN ${CMAKE_CURRENT_BINARY_DIR}/generated)
set(DESCRIPTOR_SET ${GEN}/dm_env_rpc.pb)
set(PROTO_FILES dm_env_rpc/v1/dm_env_rpc.proto google/rpc/status.proto)
set(GENERATED_SOURCES
    ${GEN}/dm_env_rpc/v1/dm_env_rpc.pb.cc ${GEN}/dm_env_rpc/v1/dm_env_rpc.grpc.pb.cc
    ${GEN}/google/rpc/status.pb.cc)

# The descriptor is rebuilt when the installed protocol modules change (a dm-env-rpc upgrade), not only
# when the script does.
execute_process(
  COMMAND ${Python3_EXECUTABLE} -c
          "import dm_env_rpc.v1.dm_env_rpc_pb2 as a, google.rpc.status_pb2 as b; print(a.__file__ + ';' + b.__file__)"
  OUTPUT_VARIABLE PROTOCOL_PB2_FILES OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE PB2_RESULT)
if(NOT PB2_RESULT EQUAL 0)
  message(FATAL_ERROR "${Python3_EXECUTABLE} cannot import dm_env_rpc: install the dm-env-rpc package for it")
endif()
add_custom_command(
  OUTPUT ${DESCRIPTOR_SET}
  COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/gen_descriptor.py ${DESCRIPTOR_SET}
  DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/gen_descriptor.py ${PROTOCOL_PB2_FILES}
  COMMENT "dm_env_rpc FileDescriptorSet from the installed Python package")
# google/protobuf/any.proto is compiled into libprotobuf; the other two files are generated here.
add_custom_command(
  OUTPUT ${GENERATED_SOURCES}
  COMMAND ${PROTOC} --descriptor_set_in=${DESCRIPTOR_SET} --cpp_out=${GEN} --grpc_out=${GEN}
          --plugin=protoc-gen-grpc=${GRPC_CPP_PLUGIN} ${PROTO_FILES}
  DEPENDS ${DESCRIPTOR_SET}
  COMMENT "C++ messages and gRPC stubs for dm_env_rpc")

add_executable(safe_actor_critic
  src/main.cpp src/env_client.cpp src/safe_actor_critic.cpp ${GENERATED_SOURCES})
target_include_directories(safe_actor_critic PRIVATE ${GEN} src)
target_link_libraries(safe_actor_critic PRIVATE PkgConfig::GRPC Eigen3::Eigen)
target_compile_options(safe_actor_critic PRIVATE -Wall -Wextra)
# The generated code is not ours to warn about.
set_source_files_properties(${GENERATED_SOURCES} PROPERTIES COMPILE_OPTIONS "-w")
