"""NMPC controller node: QP with velocity dampers, CF detection and reference predictor."""
