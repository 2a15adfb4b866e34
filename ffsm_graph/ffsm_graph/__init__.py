"""Graph glue for ffsm-nmpc: topic names, QoS, message conversion, parameter specs, launcher, recorder, bag tools, evaluation, scenarios, ./ffsm CLI."""
