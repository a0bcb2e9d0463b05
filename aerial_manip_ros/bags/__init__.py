"""rosbag2 recording, replay, offline evaluation and reports."""
