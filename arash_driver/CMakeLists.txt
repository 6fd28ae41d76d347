# arash_driver: the Python package plus its native real-time core (native/, C++17), compiled
# into the extension module arash_driver._native with nanobind. Two ways in:
#  * pip (scikit-build-core, pyproject.toml): what ros_ws/setup.sh does. Pinocchio's C++ headers
#    and libraries come from the `pin` wheel's prefix (`python -m cmeel cmake`), nanobind from
#    its wheel.
#  * colcon on a lab machine with ROS 2 (package.xml, ament_cmake): Pinocchio from
#    ros-jazzy-pinocchio, nanobind from pip or python3-nanobind-dev.
cmake_minimum_required(VERSION 3.18)
project(arash_driver LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.10 COMPONENTS Interpreter Development.Module REQUIRED)

# Prefixes of the pip-installed C++ dependencies (no-ops where the ROS install provides them).
execute_process(COMMAND "${Python_EXECUTABLE}" -m cmeel cmake
  OUTPUT_VARIABLE _cmeel_prefix OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET RESULT_VARIABLE _cmeel_rc)
if(_cmeel_rc EQUAL 0 AND EXISTS "${_cmeel_prefix}")
  list(PREPEND CMAKE_PREFIX_PATH "${_cmeel_prefix}")
endif()
execute_process(COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_VARIABLE _nanobind_dir OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET RESULT_VARIABLE _nanobind_rc)
if(_nanobind_rc EQUAL 0)
  list(PREPEND CMAKE_PREFIX_PATH "${_nanobind_dir}")
endif()

find_package(nanobind CONFIG QUIET)
if(NOT nanobind_FOUND)
  message(FATAL_ERROR "arash_driver: nanobind not found. Install it (pip install nanobind) into "
                      "the Python that builds this package: ${Python_EXECUTABLE}")
endif()
find_package(pinocchio CONFIG QUIET)
if(NOT pinocchio_FOUND)
  message(FATAL_ERROR "arash_driver: Pinocchio's C++ package not found. Install the pip wheels "
                      "'pin', 'cmeel-eigen' and 'cmeel-urdfdom-headers' (ros_ws/requirements.txt), "
                      "or ros-jazzy-pinocchio on a ROS 2 machine.")
endif()
find_package(Threads REQUIRED)

# rcl, for the 1 kHz topics published and taken from native threads (dds.cpp): the ros-jazzy-*
# wheels install their headers (include/<package>/<package>/...) and libraries into the venv's
# prefix; a ROS install has the same layout under each AMENT_PREFIX_PATH entry.
execute_process(COMMAND "${Python_EXECUTABLE}" -c "import sys; print(sys.prefix)"
  OUTPUT_VARIABLE _python_prefix OUTPUT_STRIP_TRAILING_WHITESPACE)
set(_ros_prefixes "${_python_prefix}")
if(DEFINED ENV{AMENT_PREFIX_PATH})
  string(REPLACE ":" ";" _ament_prefixes "$ENV{AMENT_PREFIX_PATH}")
  list(APPEND _ros_prefixes ${_ament_prefixes})
endif()
list(APPEND _ros_prefixes /opt/ros/jazzy)
set(_rcl_prefix "")
foreach(_prefix IN LISTS _ros_prefixes)
  if(NOT _rcl_prefix AND EXISTS "${_prefix}/include/rcl/rcl/rcl.h")
    set(_rcl_prefix "${_prefix}")
  endif()
endforeach()
if(NOT _rcl_prefix)
  message(FATAL_ERROR "arash_driver: rcl's headers (include/rcl/rcl/rcl.h) not found under ${_ros_prefixes}. "
                      "Install the ROS 2 Jazzy wheels (ros_ws/requirements.txt: ros-jazzy-rclpy, "
                      "ros-jazzy-common-interfaces) or source a ROS 2 Jazzy install.")
endif()
file(GLOB _ros_include_dirs LIST_DIRECTORIES true "${_rcl_prefix}/include/*")
list(FILTER _ros_include_dirs EXCLUDE REGEX "/python[0-9.]*$")
set(_ros_libraries "")
foreach(_library rcl rcutils rmw rosidl_runtime_c sensor_msgs__rosidl_typesupport_c geometry_msgs__rosidl_typesupport_c)
  find_library(_found_${_library} NAMES ${_library} PATHS "${_rcl_prefix}/lib" NO_DEFAULT_PATH)
  if(NOT _found_${_library})
    message(FATAL_ERROR "arash_driver: lib${_library}.so not found in ${_rcl_prefix}/lib")
  endif()
  list(APPEND _ros_libraries "${_found_${_library}}")
endforeach()
message(STATUS "arash_driver: rcl from ${_rcl_prefix}")

# The native core in layers (native/README.md), one static library each, linked into the one
# nanobind module. Includes are written from native/ ("rt/ring.hpp"); a layer links only the
# layers below it, so the real-time core (rt, protocol, driver, control) and the emulator are
# built without rcl: only arash_native_ros includes and links it.
function(arash_native_layer name)
  file(GLOB _sources CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/native/${name}/*.cpp")
  add_library(arash_native_${name} STATIC ${_sources})
  target_include_directories(arash_native_${name} PUBLIC native)
  set_target_properties(arash_native_${name} PROPERTIES POSITION_INDEPENDENT_CODE ON)
  target_compile_options(arash_native_${name} PRIVATE -Wall -Wextra -Wno-unused-parameter)
endfunction()
arash_native_layer(rt)
target_link_libraries(arash_native_rt PUBLIC Threads::Threads)
arash_native_layer(protocol)
target_link_libraries(arash_native_protocol PUBLIC arash_native_rt)
arash_native_layer(driver)
target_link_libraries(arash_native_driver PUBLIC arash_native_protocol arash_native_rt ${CMAKE_DL_LIBS})
arash_native_layer(control)
target_link_libraries(arash_native_control PUBLIC arash_native_driver pinocchio::pinocchio ${CMAKE_DL_LIBS})
arash_native_layer(emulator)
target_link_libraries(arash_native_emulator PUBLIC arash_native_control arash_native_driver)
arash_native_layer(ros)
target_include_directories(arash_native_ros SYSTEM PUBLIC ${_ros_include_dirs})
target_link_libraries(arash_native_ros PUBLIC arash_native_control arash_native_driver ${_ros_libraries})

file(GLOB _binding_sources CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/native/bindings/*.cpp")
nanobind_add_module(_native NB_STATIC ${_binding_sources})
target_link_libraries(_native PRIVATE arash_native_ros arash_native_emulator arash_native_control)
target_compile_options(_native PRIVATE -Wall -Wno-unused-parameter)

# The layering, checked on every build: no library below ros/ may reference an rcl, rmw, rcutils
# or rosidl symbol (nm lists what each object file needs; cmake/check_no_ros_symbols.cmake).
set(_rcl_free_layers rt protocol driver control emulator)
set(_rcl_free_archives "")
foreach(_layer IN LISTS _rcl_free_layers)
  list(APPEND _rcl_free_archives "$<TARGET_FILE:arash_native_${_layer}>")
endforeach()
add_custom_target(arash_native_no_rcl ALL
  COMMAND "${CMAKE_COMMAND}" "-DNM=${CMAKE_NM}" "-DARCHIVES=${_rcl_free_archives}"
          -P "${CMAKE_CURRENT_SOURCE_DIR}/cmake/check_no_ros_symbols.cmake"
  COMMAND_EXPAND_LISTS VERBATIM)
foreach(_layer IN LISTS _rcl_free_layers)
  add_dependencies(arash_native_no_rcl arash_native_${_layer})
endforeach()
add_dependencies(_native arash_native_no_rcl)

# The real-time benchmark's floor: a host with no ROS and no Python that answers each STATE at
# once (tools/floor_host.cpp; the codec and thread set-up of the core, nothing else).
add_executable(arash_floor_host tools/floor_host.cpp)
target_link_libraries(arash_floor_host PRIVATE arash_native_protocol arash_native_rt)
target_compile_options(arash_floor_host PRIVATE -Wall -Wextra)

# The C++ unit tests of the pure parts (native/test/; test/native/test_native_units.py runs
# them): linked against the real-time layers alone, without rcl, so a reference to ROS there
# would fail the link.
file(GLOB _unit_sources CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/native/test/*.cpp")
add_executable(arash_native_units ${_unit_sources})
target_link_libraries(arash_native_units PRIVATE arash_native_control arash_native_driver arash_native_protocol
                                                 arash_native_rt)
target_compile_options(arash_native_units PRIVATE -Wall -Wextra -Wno-unused-parameter)

# Find Pinocchio's shared libraries at run time where the build found them (the pin wheel's
# prefix inside the same virtual environment, or /opt/ros/jazzy).
get_target_property(_pinocchio_location pinocchio::pinocchio_default IMPORTED_LOCATION_RELEASE)
if(_pinocchio_location)
  get_filename_component(_pinocchio_libdir "${_pinocchio_location}" DIRECTORY)
  set_target_properties(_native PROPERTIES INSTALL_RPATH "${_pinocchio_libdir};${_rcl_prefix}/lib"
                                           BUILD_WITH_INSTALL_RPATH OFF)
  set_target_properties(arash_native_units PROPERTIES INSTALL_RPATH "${_pinocchio_libdir}" BUILD_WITH_INSTALL_RPATH OFF)
endif()

if(SKBUILD)
  install(TARGETS _native LIBRARY DESTINATION arash_driver)
  install(TARGETS arash_floor_host arash_native_units RUNTIME DESTINATION "${SKBUILD_SCRIPTS_DIR}")  # .venv/bin
else()
  find_package(ament_cmake REQUIRED)
  find_package(ament_cmake_python REQUIRED)
  ament_python_install_package(${PROJECT_NAME})
  install(TARGETS _native LIBRARY DESTINATION "${PYTHON_INSTALL_DIR}/${PROJECT_NAME}")
  install(PROGRAMS scripts/driver_node scripts/emulator DESTINATION lib/${PROJECT_NAME})
  install(TARGETS arash_floor_host arash_native_units RUNTIME DESTINATION lib/${PROJECT_NAME})
  ament_package()
endif()
