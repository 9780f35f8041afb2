"""The service core, the robot's safety path: the daemon's lifecycle, the fixed-rate control loop,
the trajectory executor and systemd's sd_notify.

It imports drivers and nothing of the API, the behaviours or the command lines: whatever a client
or a learner does, the loop, the limits, the e-stop and the watchdogs live here.
"""
