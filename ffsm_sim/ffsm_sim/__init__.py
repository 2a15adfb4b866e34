"""FFSM plant simulator node (realtime and lockstep modes)."""
