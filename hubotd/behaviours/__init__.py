"""What the robot does with people: the hand-to-hand trial loop (seed 2005), the gesture memory of
imitation (seed 2004), the behaviour coordinator and its modes."""
