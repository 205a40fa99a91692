"""The ROS wing on top: process launching, the gripper graph runner, the composed graph.

Above nodes/ (it starts them) and below cli/; with nodes/ the only place that imports rclpy
(the graph probe, the composed graph). See docs/ARCHITECTURE.md."""
