cmake_minimum_required(VERSION 3.0.2)
project(umbrella_msgs)

find_package(catkin REQUIRED COMPONENTS message_generation std_msgs geometry_msgs)

add_message_files(
  FILES
  Dispatch.msg
  PlanSummary.msg
  TaskEvent.msg
)

add_service_files(
  FILES
  SubmitTask.srv
  CancelTask.srv
  ListTasks.srv
)

generate_messages(DEPENDENCIES std_msgs geometry_msgs)

catkin_package(CATKIN_DEPENDS message_runtime std_msgs geometry_msgs)

# roslaunch umbrella_msgs bridge.launch: the wrapper that starts `umbrella bridge ros1`, the
# launch file, an example rosparam YAML and the rviz view.
catkin_install_python(PROGRAMS scripts/umbrella_bridge
  DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
install(DIRECTORY launch rviz config
  DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION})
