"""What a user watches: the system drawn from its state, animated rollouts (GIF, MP4, 3-D HTML) and
time plots of a trajectory."""
