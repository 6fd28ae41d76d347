# Building a ROS interface package against the ROS 2 Jazzy wheels of PyPI (ros_ws/setup.sh,
# through scikit-build-core): included by the packages' CMakeLists.txt, a no-op unless
# scikit-build-core drives the build (SKBUILD), so colcon with a ROS install is unaffected.
#
# The wheels install their CMake packages under the virtual environment's prefix, but the
# targets they export (<pkg>__rosidl_generator_py) carry the include paths of the interpreter
# that built the wheels (/opt/python/cp312-cp312/include/python3.12 and its numpy headers),
# which do not exist here: CMake refuses to generate with a non-existent INTERFACE include
# directory. At the end of the configure step every imported target's missing Python and
# numpy include directories are pointed at this interpreter's.
if(NOT SKBUILD)
  return()
endif()

# The venv's prefix holds the wheels' share/<pkg>/cmake: find_package looks there first.
execute_process(
  COMMAND "${Python3_EXECUTABLE}" -c "import sys; print(sys.prefix)"
  OUTPUT_VARIABLE _ros_wheels_prefix OUTPUT_STRIP_TRAILING_WHITESPACE COMMAND_ERROR_IS_FATAL ANY)
list(PREPEND CMAKE_PREFIX_PATH "${_ros_wheels_prefix}")
# rosidl's generators find the type supports through the ament index (AMENT_PREFIX_PATH), which
# ros_ws/env.sh exports; setup.sh builds without it.
if("$ENV{AMENT_PREFIX_PATH}" STREQUAL "")
  set(ENV{AMENT_PREFIX_PATH} "${_ros_wheels_prefix}")
elseif(NOT ":$ENV{AMENT_PREFIX_PATH}:" MATCHES ":${_ros_wheels_prefix}:")
  set(ENV{AMENT_PREFIX_PATH} "${_ros_wheels_prefix}:$ENV{AMENT_PREFIX_PATH}")
endif()
find_package(Python3 REQUIRED COMPONENTS Interpreter Development NumPy)

# Python reaches an interface through its C type support: the C++ generators and type supports
# (about two thirds of the build) are left out here; colcon with a ROS install builds them all.
# The package's own find_package(rosidl_default_generators) is a no-op after this one (ament's
# config files include once).
find_package(rosidl_default_generators REQUIRED)
list(FILTER AMENT_EXTENSIONS_rosidl_generate_idl_interfaces EXCLUDE REGEX "^rosidl_(generator|typesupport)[a-z_]*_cpp:")

function(_ros_wheels_point_includes_at_this_python)
  get_directory_property(_targets DIRECTORY "${CMAKE_SOURCE_DIR}" IMPORTED_TARGETS)
  foreach(_target IN LISTS _targets)
    get_target_property(_includes ${_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT _includes)
      continue()
    endif()
    set(_fixed "")
    set(_changed FALSE)
    foreach(_dir IN LISTS _includes)
      if(NOT EXISTS "${_dir}" AND _dir MATCHES "/numpy/(_core/)?include$")
        list(APPEND _fixed ${Python3_NumPy_INCLUDE_DIRS})
        set(_changed TRUE)
      elseif(NOT EXISTS "${_dir}" AND _dir MATCHES "/include/python3\\.[0-9]+$")
        list(APPEND _fixed ${Python3_INCLUDE_DIRS})
        set(_changed TRUE)
      else()
        list(APPEND _fixed "${_dir}")
      endif()
    endforeach()
    if(_changed)
      list(REMOVE_DUPLICATES _fixed)
      set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_fixed}")
    endif()
  endforeach()
endfunction()
cmake_language(DEFER DIRECTORY "${CMAKE_SOURCE_DIR}" CALL _ros_wheels_point_includes_at_this_python)
