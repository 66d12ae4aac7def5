"""Recording and replay: the rosbag2 (MCAP) bag format (format; no ROS), the recorder and
replayer nodes, counterfactual replay and rescoring (counterfactual; no ROS), and the
Foxglove live sink (foxglove)."""
