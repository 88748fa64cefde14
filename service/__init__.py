"""Service: REST + gRPC over one shared detector and batcher."""
