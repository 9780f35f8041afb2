"""Recording: every session to MCAP (state, commands, scores, raw bus traffic), in JSON with the
robot's frames and model for a viewer, or as ROS 2 topics in CDR (``[record] profile``); CAN
traffic as candump logs, the reader that opens a recording (also one cut short by ``kill -9``),
and the optional live view for Foxglove (``docs/recording.md``)."""
