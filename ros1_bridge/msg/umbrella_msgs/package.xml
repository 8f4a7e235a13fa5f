<?xml version="1.0"?>
<package format="2">
  <name>umbrella_msgs</name>
  <version>0.1.0</version>
  <description>
    Messages and services of the UMBRELLA multi-robot planner: per-robot dispatches,
    plan summaries, task events, and task submission/cancellation/listing services.
  </description>
  <maintainer email="umbrella@example.invalid">UMBRELLA-rs developers</maintainer>
  <license>MIT OR Apache-2.0</license>

  <buildtool_depend>catkin</buildtool_depend>
  <build_depend>message_generation</build_depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <exec_depend>message_runtime</exec_depend>
  <!-- launch/bridge.launch; rviz/umbrella.rviz needs rviz (not a dependency: rviz:=true) -->
  <exec_depend>roslaunch</exec_depend>
</package>
