"""Pure-numpy model of the planar free-floating satellite manipulator (kinematics, dynamics, generalized Jacobian). No ROS imports."""
from ffsm_model.model import (  # noqa: F401
    FfsmModel, LinkParams, default_model, model_from_dict, model_to_dict,
)

__all__ = ['FfsmModel', 'LinkParams', 'default_model', 'model_from_dict', 'model_to_dict']
