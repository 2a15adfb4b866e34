"""The FFSM model derived symbolically (CasADi), shared by the IPOPT peer (``ffsm_bench.peer_ipopt``)
and the avoidability check (``ffsm_eval.avoidability``); moved here from the peer (issue 18) so the
evaluation does not import the benchmarks. The derivation is described in the peer's docstring.
"""
from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from ffsm_model.model import FfsmModel

__all__ = ['SymbolicModel', 'ensure_casadi']


def ensure_casadi(install: bool = True, log: Callable[[str], None] = print) -> Any:
    """Import casadi; if it is missing and ``install``, ``pip install -c constraints.txt casadi``.

    Returns the casadi module. Raises ImportError when it cannot be had.
    """
    try:
        import casadi
        return casadi
    except ImportError:
        if not install:
            raise
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[2]
    cmd = [sys.executable, '-m', 'pip', 'install', '--disable-pip-version-check', '-q',
           '-c', str(root / 'constraints.txt'), 'casadi']
    log('ffsm bench: casadi (optional `bench` extra) is missing; installing it: ' + ' '.join(cmd))
    subprocess.check_call(cmd)
    import importlib
    importlib.invalidate_caches()
    import casadi
    return casadi


# --------------------------------------------------------------------------------------------
# symbolic model

class SymbolicModel:
    """CasADi (SX) functions of the zero-momentum planar FFSM, derived from the kinetic energy.

    Functions (all CasADi ``Function`` objects, numeric or symbolic arguments):

    * ``H(theta) -> (n, n)`` generalized inertia [kg m^2] (Eq. 3)
    * ``c(theta, theta_dot) -> (n,)`` generalized Coriolis/centrifugal torque [N m] (Eq. 3)
    * ``a(theta) -> (n,)`` base attitude rate per joint rate, ``psi0_dot = a . theta_dot`` [-]
    * ``W_psi(theta) -> (W00 (1,), W0 (n,))`` the base-attitude row of the CoM-frame inertia:
      angular momentum about the system CoM ``L = W00 psi0_dot + W0 . theta_dot`` [kg m^2]
    * ``ee(psi0, theta) -> (2,)`` end-effector position in ``world`` [m]
    * ``joints(psi0, theta) -> (2, n+1)`` joints 1..n and the EE tip in ``world`` [m]
    * ``base(psi0, theta) -> (2,)`` base CoM in ``world`` [m]
    * ``mount(psi0, theta) -> (2,)`` joint 1 in ``world`` [m]
    * ``xdot(x, tau) -> (2n+1,)`` time derivative of ``x = [theta, theta_dot, psi0]``
    * ``rk4(x, tau, dt) -> x_next`` one classical RK4 step [s]
    """

    def __init__(self, model: FfsmModel) -> None:
        """``model``: the one description of the arm (``ffsm_model.model.FfsmModel``); its numbers
        are read here, nothing else is copied."""
        ca = ensure_casadi()
        if not isinstance(model, FfsmModel):
            raise TypeError(f'SymbolicModel needs an ffsm_model.model.FfsmModel, got {type(model).__name__}')
        self.model = model
        n = model.n
        self.n = n
        m0, I0, mount = model.m0, model.I0, model.mount
        a = [lk.a for lk in model.links]
        b = [lk.b for lk in model.links]
        m = [lk.m for lk in model.links]
        I = [lk.I for lk in model.links]  # noqa: E741  (the paper's symbol)
        psi = ca.SX.sym('psi0')
        th = ca.SX.sym('theta', n)
        psid = ca.SX.sym('psi0_dot')
        thd = ca.SX.sym('theta_dot', n)

        def e(phi: Any) -> Any:
            return ca.vertcat(ca.cos(phi), ca.sin(phi))

        # positions relative to the base CoM
        phis = []
        phi = psi
        for i in range(n):
            phi = phi + th[i]
            phis.append(phi)
        mx, my = mount
        joint = ca.vertcat(mx * ca.cos(psi) - my * ca.sin(psi), mx * ca.sin(psi) + my * ca.cos(psi))
        joints_rel = [joint]
        coms_rel = []
        for i in range(n):
            coms_rel.append(joint + a[i] * e(phis[i]))
            joint = joint + (a[i] + b[i]) * e(phis[i])
            joints_rel.append(joint)
        mtot = m0 + sum(m)
        com_rel = sum((m[i] * coms_rel[i] for i in range(n)), ca.SX.zeros(2)) / mtot
        # world positions: the system CoM is the origin
        base_w = -com_rel
        coms_w = [c - com_rel for c in coms_rel]
        joints_w = [j - com_rel for j in joints_rel]

        gen = ca.vertcat(psi, th)
        gen_d = ca.vertcat(psid, thd)
        bodies = [(m0, I0, base_w, psid)]
        omega = psid
        for i in range(n):
            omega = omega + thd[i]
            bodies.append((m[i], I[i], coms_w[i], omega))
        ke = 0
        ang = 0
        for mass, inertia, pos, om in bodies:
            vel = ca.jtimes(pos, gen, gen_d)
            ke = ke + 0.5 * mass * ca.dot(vel, vel) + 0.5 * inertia * om ** 2
            ang = ang + mass * (pos[0] * vel[1] - pos[1] * vel[0]) + inertia * om
        # Reduced kinetic energy, compactly. With the CoM at the origin every point is
        # p = R(psi0) s(theta), s in base axes, so psi0 is the overall rotation and
        # T = 1/2 [psi0_dot, theta_dot] W(theta) [psi0_dot, theta_dot]^T with
        #   W00 = sum m |s|^2 + sum I,  W0j = sum m (s x ds/dtheta_j) + sum_{i>=j} I_i,
        #   Wjk = sum m (ds/dtheta_j . ds/dtheta_k) + sum_{i>=max(j,k)} I_i.
        # The angular momentum is dT/dpsi0_dot = W00 psi0_dot + W0. theta_dot = 0, hence
        # a = -W0. / W00 and H = W.. - W0.^T W0. / W00 (the Schur complement, H of Eq. 3).
        s_bodies = [ca.substitute(pos, psi, 0.0) for _, _, pos, _ in bodies]
        masses = [m0] + list(m)
        inertias = [I0] + list(I)
        W00 = sum(inertias)
        W0 = ca.SX.zeros(1, n)
        Wtt = ca.SX.zeros(n, n)
        for body, (mass, s_b) in enumerate(zip(masses, s_bodies)):
            Jb = ca.jacobian(s_b, th)
            W00 = W00 + mass * ca.dot(s_b, s_b)
            W0 = W0 + mass * (s_b[0] * Jb[1, :] - s_b[1] * Jb[0, :])
            Wtt = Wtt + mass * ca.mtimes(Jb.T, Jb)
            if body >= 1:
                ones = ca.DM([[1.0 if j < body else 0.0] for j in range(n)])
                W0 = W0 + inertias[body] * ones.T
                Wtt = Wtt + inertias[body] * ca.mtimes(ones, ones.T)
        a_vec = ca.cse(-W0.T / W00)
        H = ca.cse(Wtt - ca.mtimes(W0.T, W0) / W00)
        Hthd = ca.mtimes(H, thd)
        c = ca.cse(ca.jtimes(Hthd, th, thd) - 0.5 * ca.gradient(ca.dot(thd, Hthd), th))

        self.H = ca.Function('H', [th], [H], ['theta'], ['H'])
        self.c = ca.Function('c', [th, thd], [c], ['theta', 'theta_dot'], ['c'])
        self.a = ca.Function('a', [th], [a_vec], ['theta'], ['a'])
        # the base-attitude row of W: angular momentum about the CoM = W00 psi0_dot + W0 . theta_dot
        # (ffsm_eval.avoidability uses it for a non-zero angular momentum, Routh's reduction)
        self.W_psi = ca.Function('W_psi', [th], [W00, W0.T], ['theta'], ['W00', 'W0'])
        self.ee = ca.Function('ee', [psi, th], [joints_w[-1]], ['psi0', 'theta'], ['ee'])
        self.joints = ca.Function('joints', [psi, th], [ca.horzcat(*joints_w)], ['psi0', 'theta'],
                                  ['joints'])
        self.base = ca.Function('base', [psi, th], [base_w], ['psi0', 'theta'], ['base'])
        self.mount = ca.Function('mount', [psi, th], [joints_w[0]], ['psi0', 'theta'], ['mount'])
        self.kinetic_energy = ca.Function('T', [psi, th, psid, thd], [ke])
        self.angular_momentum = ca.Function('L', [psi, th, psid, thd], [ang])

        x = ca.SX.sym('x', 2 * n + 1)
        tau = ca.SX.sym('tau', n)
        th_x, thd_x = x[:n], x[n:2 * n]
        thdd = ca.solve(self.H(th_x), tau - self.c(th_x, thd_x))
        xdot = ca.cse(ca.vertcat(thd_x, thdd, ca.dot(self.a(th_x), thd_x)))
        self.xdot = ca.Function('xdot', [x, tau], [xdot], ['x', 'tau'], ['xdot'])
        dt = ca.SX.sym('dt')
        k1 = self.xdot(x, tau)
        k2 = self.xdot(x + dt / 2 * k1, tau)
        k3 = self.xdot(x + dt / 2 * k2, tau)
        k4 = self.xdot(x + dt * k3, tau)
        self.rk4 = ca.Function('rk4', [x, tau, dt], [x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)],
                               ['x', 'tau', 'dt'], ['x_next'])

    def collision_points(self, points_per_link: int) -> tuple[Any, float]:
        """Function ``(psi0, theta) -> (2, n*points_per_link)`` of link sample points, and the
        largest half-spacing [m] (the inflation that makes the sampled constraint sound)."""
        ca = ensure_casadi()
        n = self.n
        psi = ca.SX.sym('psi0')
        th = ca.SX.sym('theta', n)
        J = self.joints(psi, th)
        starts = [J[:, i] for i in range(n + 1)]   # joint 1 (the mount) .. joint n, EE
        pts = []
        half = 0.0
        k = max(int(points_per_link), 2)
        for i in range(n):
            s0, s1 = starts[i], starts[i + 1]
            for j in range(k):
                pts.append(s0 + (s1 - s0) * (j / (k - 1)))
            half = max(half, 0.5 * self.model.links[i].length / (k - 1))
        return ca.Function('pts', [psi, th], [ca.horzcat(*pts)]), half
