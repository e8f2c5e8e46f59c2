cmake_minimum_required(VERSION 3.16)
project(bee_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

# The ROS 2 PyPI wheels export CMake targets whose INTERFACE_INCLUDE_DIRECTORIES name the
# Python of the machine that built them (/opt/python/cp311-cp311/...). Point every imported
# target that carries such a directory at this interpreter's and numpy's include directories
# instead. Only targets inside this build are touched; nothing outside the repo is written.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)
function(bee_fix_foreign_python_includes)
  get_property(_dirs DIRECTORY "${CMAKE_CURRENT_SOURCE_DIR}" PROPERTY IMPORTED_TARGETS)
  foreach(_t IN LISTS _dirs)
    get_target_property(_inc "${_t}" INTERFACE_INCLUDE_DIRECTORIES)
    if(_inc AND "${_inc}" MATCHES "/opt/python/")
      set(_new "")
      foreach(_d IN LISTS _inc)
        if(NOT "${_d}" MATCHES "/opt/python/")
          list(APPEND _new "${_d}")
        endif()
      endforeach()
      list(APPEND _new ${Python3_INCLUDE_DIRS} ${Python3_NumPy_INCLUDE_DIRS})
      list(REMOVE_DUPLICATES _new)
      set_target_properties("${_t}" PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_new}")
    endif()
  endforeach()
endfunction()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/DriveSignal.msg"
  "msg/WrenchBlock.msg"
  "msg/ControllerState.msg"
  "msg/FlightEvent.msg"
  "msg/Feedforward.msg"
  "msg/SimTick.msg"
  "msg/MocapSync.msg"
  "msg/RecorderProgress.msg"
  "srv/ComputeFeedforward.srv"
  "srv/SetMode.srv"
  "srv/StartFlight.srv"
  "srv/StartRecording.srv"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs
)
bee_fix_foreign_python_includes()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
