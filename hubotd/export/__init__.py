"""Exports of what the robot did into formats others learn from: the hand-to-hand candidates of a
recording as a LeRobotDataset (``hubotd export lerobot``, :mod:`hubotd.export.lerobot`), read
off the recording as episodes (:mod:`hubotd.export.episodes`)."""
