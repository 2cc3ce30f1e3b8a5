"""A ROS-shaped simulated fleet (ros2_sim.sim): TurtleBot3-like unicycles that take
Twist / TwistStamped CDR and publish PoseStamped / Odometry CDR over Zenoh, keyed as
zenoh-bridge-ros2dds keys them, or with `ros2.transport = "rmw_zenoh"` as rmw_zenoh does
(keys with type and hash, attachments, liveliness tokens: ros2_sim.rmw). Options: the
run's identity (`--identity`, security on), odometry that starts at (0, 0, 0) where each
robot stands (`--odom-at-zero`, as a TurtleBot3's does). For tests of plant = "ros2" and
for trying the bridge out."""
