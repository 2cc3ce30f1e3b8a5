"""A ROS-shaped simulated fleet (ros2_sim.sim): TurtleBot3-like unicycles that take
Twist / TwistStamped CDR and publish PoseStamped / Odometry CDR over plain Zenoh, keyed as
zenoh-bridge-ros2dds keys them. For tests of plant = "ros2" and for trying the bridge out."""
