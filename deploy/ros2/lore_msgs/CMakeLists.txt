cmake_minimum_required(VERSION 3.8)
project(lore_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Viewpoint.msg"
  "msg/ObservationBelief.msg"
  "msg/TeachStatus.msg"
  "srv/StartTeach.srv"
  "srv/StartObservation.srv"
  "srv/EndSession.srv"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
