# cmake -DNM=<nm> -DARCHIVES=<a;b;...> -P check_no_ros_symbols.cmake
# Fails when any archive references (defined or undefined) an rcl, rmw, rcutils or rosidl symbol:
# the layers below native/ros/ are built without ROS (native/README.md), and this says so on every build.
if(NOT NM)
  message(FATAL_ERROR "check_no_ros_symbols: no nm (CMAKE_NM is empty)")
endif()
foreach(_archive IN LISTS ARCHIVES)
  execute_process(COMMAND "${NM}" -A "${_archive}" OUTPUT_VARIABLE _symbols RESULT_VARIABLE _rc ERROR_QUIET)
  if(NOT _rc EQUAL 0)
    message(FATAL_ERROR "check_no_ros_symbols: ${NM} ${_archive} failed (${_rc})")
  endif()
  string(REGEX MATCHALL "[^\n]* [UTtDdBbRrVvWw] (rcl|rmw|rcutils|rosidl)_[^\n]*" _found "${_symbols}")
  if(_found)
    string(REPLACE ";" "\n" _found "${_found}")
    message(FATAL_ERROR "check_no_ros_symbols: ${_archive} references ROS symbols, "
                        "but only native/ros/ may:\n${_found}")
  endif()
  message(STATUS "check_no_ros_symbols: ${_archive}: no rcl/rmw/rcutils/rosidl symbol")
endforeach()
