"""The FFSM model as ROS parameters, shared by the simulator and the controller node (pure: no rclpy).

Both nodes declare the same names, so one scenario (or one params file section) configures the
plant and the controller's model alike, and the controller never imports the simulator package::

    model_m0, model_I0          float       base mass [kg], base inertia about its CoM [kg m^2]
    model_base_size             float[2]    base rectangle (width along base x, height) [m]
    model_mount                 float[2]    joint 1 in the base frame [m]
    link_a, link_b, link_m, link_I float[n] per link: joint -> CoM a_i [m], CoM -> next joint b_i [m],
                                            mass m_i [kg], inertia I_i about the CoM [kg m^2]

The number of joints n is the length of ``link_a``; the other per-link lists must have the same
length. The defaults are read from ``ffsm_model.model.default_model()`` (the paper's system): the
model has one description, ``FfsmModel``; these specs are its ROS-parameter form
(:func:`model_from_params` / :func:`model_to_params`), and a scenario's ``model:`` mapping its
file form (``model_from_dict`` / ``model_to_dict``, ``links`` as a list of ``{a, b, m, I}``).
"""
from __future__ import annotations

from typing import Any, Mapping

from ffsm_model.paramspec import ParamSpec, validate_params
from ffsm_model.errors import ConfigError
from ffsm_model.model import FfsmModel, LinkParams, default_model

__all__ = ['MODEL_SPECS', 'MODEL_PARAM_NAMES', 'model_from_params', 'model_to_params']

_DEF = default_model()
_LINKS = _DEF.links

MODEL_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec('model_m0', 'float', _DEF.m0, 'base mass m0 [kg]', min=0.0, exclusive_min=True),
    ParamSpec('model_I0', 'float', _DEF.I0, 'base moment of inertia I0 about its CoM [kg m^2]',
              min=0.0, exclusive_min=True),
    ParamSpec('model_base_size', 'float_list', list(_DEF.base_size), 'base rectangle (width along base x, height) [m]',
              min=0.0, exclusive_min=True, min_len=2, max_len=2),
    ParamSpec('model_mount', 'float_list', list(_DEF.mount), 'position of joint 1 in the base frame [m]',
              min_len=2, max_len=2),
    ParamSpec('link_a', 'float_list', [lk.a for lk in _LINKS], 'per link: joint to link CoM a_i [m] (length sets n)',
              min=0.0, min_len=1, max_len=16),
    ParamSpec('link_b', 'float_list', [lk.b for lk in _LINKS], 'per link: link CoM to next joint / EE b_i [m]',
              min=0.0, min_len=1, max_len=16),
    ParamSpec('link_m', 'float_list', [lk.m for lk in _LINKS], 'per link: mass m_i [kg]', min=0.0, exclusive_min=True,
              min_len=1, max_len=16),
    ParamSpec('link_I', 'float_list', [lk.I for lk in _LINKS], 'per link: inertia I_i about its CoM [kg m^2]',
              min=0.0, exclusive_min=True, min_len=1, max_len=16),
)

MODEL_PARAM_NAMES: tuple[str, ...] = tuple(s.name for s in MODEL_SPECS)


def model_from_params(values: Mapping[str, Any]) -> FfsmModel:
    """Build the model from parameter values (missing keys take defaults; keys that are not model
    parameters are ignored, so a node can pass its whole parameter dict).

    Raises ``ConfigError`` naming the parameter: ``link_b`` (wrong length), ``link_a[0]`` (an invalid
    link, e.g. zero length), ``model_m0`` ...
    """
    v = validate_params(MODEL_SPECS, {k: values[k] for k in MODEL_PARAM_NAMES if k in values})
    n = len(v['link_a'])
    for key in ('link_b', 'link_m', 'link_I'):
        if len(v[key]) != n:
            raise ConfigError(key, f'needs {n} values (one per link, as link_a)', v[key])
    links = []
    for i in range(n):
        try:
            links.append(LinkParams(v['link_a'][i], v['link_b'][i], v['link_m'][i], v['link_I'][i]))
        except ConfigError as exc:
            raise ConfigError(f'link_{exc.name}[{i}]', str(exc).split(': ', 1)[1]) from None
    try:
        return FfsmModel(m0=v['model_m0'], I0=v['model_I0'], base_size=tuple(v['model_base_size']),
                         mount=tuple(v['model_mount']), links=tuple(links))
    except ConfigError as exc:
        raise ConfigError('model_' + exc.name, str(exc).split(': ', 1)[1]) from None


def model_to_params(model: FfsmModel) -> dict[str, Any]:
    """Inverse of :func:`model_from_params`: plain floats and lists, ready for a params file."""
    links = model.links
    return {'model_m0': float(model.m0), 'model_I0': float(model.I0),
            'model_base_size': [float(x) for x in model.base_size],
            'model_mount': [float(x) for x in model.mount],
            'link_a': [float(lk.a) for lk in links], 'link_b': [float(lk.b) for lk in links],
            'link_m': [float(lk.m) for lk in links], 'link_I': [float(lk.I) for lk in links]}
