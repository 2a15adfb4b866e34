"""Benchmarks of ffsm-nmpc: controller step, plant, graph, the CasADi/IPOPT peer, machine description."""
