"""armpilot reference networks and ONNX bundle exporter."""
