"""Evaluation of ffsm-nmpc runs (no rclpy): bag metrics, plots, report, campaign metrics, the pure closed loop, the avoidability check."""
