"""Recorder of ffsm-nmpc (MCAP bags, /tf from the states), bag tools, Foxglove bridge."""
