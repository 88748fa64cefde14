"""Generated protobuf / gRPC code for e3grasp.v1 (do not edit; run protos/generate.py)."""
