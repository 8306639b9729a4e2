"""ROS-free core: kinematic models, paths, filters, the adaptive law, parameters, plant step."""
