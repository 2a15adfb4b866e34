"""Pure-numpy model of the planar free-floating satellite manipulator (kinematics, dynamics, generalized Jacobian). No ROS imports."""
