<?xml version="1.0"?>
<!--
  umbrella bridge ros1 as a ROS node:

    roslaunch umbrella_msgs bridge.launch scene:=lab map:=/abs/path/map.toml config:=/abs/path/umbrella.yaml

  Options come from launch arguments and from rosparam: `config` is a YAML file loaded into the
  node's private namespace, every key a flag of `umbrella bridge ros1` (iterations: 30,
  stream_hz: 10, keep_running: true, foxglove: "0.0.0.0:8765", ...; see
  config/example.yaml). Launch arguments win over the YAML. Paths should be absolute: the node
  runs in $ROS_HOME (~/.ros), where its default output directory `out` also goes.
  scripts/umbrella_bridge turns the parameters into flags and execs the binary, so roslaunch's
  SIGINT at shutdown (Ctrl-C) stops the bridge cleanly at its next step.
-->
<launch>
  <arg name="scene" default="" doc="scene name or TOML file (empty: ~scene from config, else the bridge's default)"/>
  <arg name="map" default="" doc="topic map TOML file (empty: ~map from config, else every body under its own name)"/>
  <arg name="config" default="" doc="rosparam YAML loaded into the node's private namespace"/>
  <arg name="bin" default="" doc="the umbrella binary (empty: $UMBRELLA_BIN, else umbrella on PATH)"/>
  <arg name="node" default="umbrella" doc="node name; its private namespace holds the settings"/>
  <arg name="args" default="" doc="more flags of umbrella bridge ros1, e.g. &quot;--iterations 30&quot;"/>
  <arg name="output" default="screen" doc="screen or log"/>
  <arg name="rviz" default="false" doc="also start rviz with rviz/umbrella.rviz"/>

  <node pkg="umbrella_msgs" type="umbrella_bridge" name="$(arg node)" output="$(arg output)"
        args="--bin='$(arg bin)' --scene='$(arg scene)' --map='$(arg map)' $(arg args)">
    <rosparam if="$(eval config != '')" command="load" file="$(arg config)"/>
  </node>

  <node if="$(arg rviz)" pkg="rviz" type="rviz" name="$(anon rviz)"
        args="-d $(find umbrella_msgs)/rviz/umbrella.rviz"/>
</launch>
