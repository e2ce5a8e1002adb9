"""Closed-loop simulation of a learned policy as it would be deployed: alone, under TO solved once,
or under receding-horizon TO (MPC), with noise; from a run directory or an exported ONNX file."""
