"""Export of trained networks (``cacto export``): ONNX, TorchScript, torch.export and CasADi."""
