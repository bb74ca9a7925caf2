"""WayFASTER traversability network: configs, model, ONNX export."""
