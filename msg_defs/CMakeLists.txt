cmake_minimum_required(VERSION 3.8)
project(cage_ros_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(shape_msgs REQUIRED)

# The ROS 2 message wheels from PyPI export their *__rosidl_generator_py targets with include
# directories of the container they were built in (/opt/python/cp311-cp311/...), and CMake
# refuses to generate against an imported target whose include directory does not exist.
# Drop such directories (rosidl_generator_py adds this machine's Python and NumPy headers
# itself). On a ROS install from Debian packages every directory exists: nothing changes.
get_directory_property(_cage_imported_targets IMPORTED_TARGETS)
foreach(_cage_target IN LISTS _cage_imported_targets)
  if(_cage_target MATCHES "__rosidl_generator_py$")
    get_target_property(_cage_dirs ${_cage_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(_cage_dirs)
      set(_cage_kept "")
      foreach(_cage_dir IN LISTS _cage_dirs)
        if(EXISTS "${_cage_dir}" OR _cage_dir MATCHES "^\\$<")
          list(APPEND _cage_kept "${_cage_dir}")
        else()
          message(STATUS "cage_ros_interfaces: ignoring missing include dir ${_cage_dir} of ${_cage_target}")
        endif()
      endforeach()
      set_target_properties(${_cage_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_cage_kept}")
    endif()
  endif()
endforeach()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/CageVerdict.msg"
  "srv/CheckCage.srv"
  DEPENDENCIES std_msgs geometry_msgs sensor_msgs shape_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
