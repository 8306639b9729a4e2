"""Task-space adaptive tracking control (Xu & Zhou) with a ROS-free core and thin rclpy nodes.

Four layers, each importing only those below it (``test_package_layout`` checks this from the
source):

* :mod:`adaptive_tracker.core`: kinematic models, robot descriptions, paths, filters, the law,
  the parameter table, the plant integration step. numpy and numba (the compiled law), and
  PyYAML, lxml, yourdfpy when a robot description is loaded, MuJoCo for the physics plant
  (core.physics); no rclpy.
* :mod:`adaptive_tracker.sim`: the offline simulator, Monte-Carlo batches, the continuous-time
  reference, the numpy test oracle, plots. Uses core.
* :mod:`adaptive_tracker.nodes`: the rclpy nodes, message conversions, node support. Uses core.
* :mod:`adaptive_tracker.tools`: the live demo, the benchmark, the loop observer. Uses any.
"""
