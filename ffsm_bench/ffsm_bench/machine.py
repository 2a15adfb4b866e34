"""What machine a benchmark ran on: CPU, cores, load, Python, numpy BLAS, solver versions (pure)."""
from __future__ import annotations

import os
import platform
import sys
from importlib import metadata
from typing import Any

__all__ = ['machine_info', 'format_machine']


def _cpu_model() -> str:
    try:
        with open('/proc/cpuinfo', encoding='utf-8') as f:
            for line in f:
                if line.lower().startswith('model name'):
                    return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _blas() -> str:
    """numpy's BLAS/LAPACK as numpy reports it (``show_config(mode='dicts')``)."""
    try:
        import numpy as np
        cfg = np.show_config(mode='dicts')
        deps = cfg.get('Build Dependencies', {})
        parts = []
        for key in ('blas', 'lapack'):
            d = deps.get(key, {})
            if d:
                parts.append(f"{key}={d.get('name', '?')} {d.get('version', '')}".strip())
        return ', '.join(parts) or 'unknown'
    except Exception as exc:  # numpy < 1.25 or an unusual build
        return f'unknown ({type(exc).__name__})'


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def _blas_threads() -> dict[str, str]:
    keys = ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS')
    return {k: os.environ[k] for k in keys if k in os.environ}


def machine_info() -> dict[str, Any]:
    """A JSON-able description of this machine and the software stack."""
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count()
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = None
    return {
        'cpu_model': _cpu_model(),
        'cpu_count': os.cpu_count(),
        'cpus_usable': affinity,
        'load_average_1_5_15': load,
        'platform': platform.platform(),
        'python': sys.version.split()[0],
        'python_impl': platform.python_implementation(),
        'numpy': _version('numpy'),
        'numpy_blas': _blas(),
        'blas_thread_env': _blas_threads(),
        'scipy': _version('scipy'),
        'osqp': _version('osqp'),
        'daqp': _version('daqp'),
        'piqp': _version('piqp'),
        'casadi': _version('casadi'),
    }


def format_machine(info: dict[str, Any]) -> str:
    """One readable paragraph of :func:`machine_info`."""
    load = info.get('load_average_1_5_15')
    return (f"CPU {info['cpu_model']} ({info['cpus_usable']} usable of {info['cpu_count']} cores), "
            f"load {load}, {info['platform']}\n"
            f"Python {info['python']} ({info['python_impl']}), numpy {info['numpy']} "
            f"[{info['numpy_blas']}], scipy {info['scipy']}, osqp {info['osqp']}, "
            f"daqp {info.get('daqp')}, piqp {info.get('piqp')}, casadi {info['casadi'] or 'not installed'}")
