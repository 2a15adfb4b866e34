"""Compiled twins of the controller's hot numpy code (numba, pure, no rclpy).

    ev = evaluate(bm, theta, theta_dot, psi0, dynamics=True, da=True)   # = bm.evaluate(...)
    cl = clearances(ev, psi, obstacles)                                # = dampers.clearances(...)

Same arguments, same outputs (shapes, keys, fields) as the numpy reference
``BarycentricModel.evaluate`` (``barycentric.py``) and ``dampers.clearances`` (``dampers.py``),
whose docstrings state the equations; the loops below are those expressions written out element by
element (sums in index order), so the two paths agree to rounding (``tests/test_kernels.py``:
1e-12). Why: per control step the controller evaluates the model at the Np+1 nominal points and the
clearances of every body to every obstacle at the damper steps, small arrays where numpy's per-call
cost dominated the step (issue 13, "Build cost"; measured in BENCHMARKS.md).

Fused calls (docs/history/2026-12-18-build-cost-issue13-b.md): ``damper_prepare`` and ``damper_select``
do the whole damper build of ``NmpcController._dampers`` (ordering, clearances, stopping-distance
deceleration, activation, the perturbed model and clearances, the rows' gradients, layout order,
slack weights) in two calls by calling the kernels above; ``torque_rows``, ``reference_hits``,
``seed_rows`` and the assembly's finiteness check replace the numpy glue around them. Rule kept
throughout: what numpy computes with BLAS (``@``: gemv / gemm, whose rounding depends on the shape
and on a row's position) stays numpy's, called on arrays of the same shapes and row order, so the
compiled controller's torques are the same bit for bit as before the fusion (checked on the bench
loops, 1 / 5 / 20 obstacles, 600 steps).

The JIT is cached on disk (``ffsm_model.jit``: ``cache=True``) in the virtual environment, ``<sys.prefix>/numba_cache``
unless ``NUMBA_CACHE_DIR`` says otherwise: the first process after an install compiles (a few
seconds, reported by ``tools/step_parts.py``), later ones load the machine code.

``AVAILABLE`` is False when numba cannot be imported; the controller then uses the numpy path
(``NmpcController(kernels='auto')``).
"""
from __future__ import annotations

import math

import numpy as np

from ffsm_model.jit import AVAILABLE, jit
from ffsm_nmpc_node.dampers import BodyClearance

__all__ = ['AVAILABLE', 'evaluate', 'clearances', 'damper_rows', 'damper_prepare', 'damper_select', 'reference_hits',
           'torque_rows', 'seed_rows', 'linearise',
           'stopping_distance', 'assemble_arrays', 'daqp_problem', 'warm_up']

@jit
def _evaluate_kernel(W, S, G, Idiag, alpha, bl, theta, theta_dot, psi0, dyn, want_a, want_da,
                     points, dpoints, corners, phi_out, a_out, H_out, c_out, da_out):
    N, n = theta.shape
    P = W.shape[0]
    K = n + 1
    e = np.empty((K, 2))
    D = np.empty((K, K))
    GS = np.empty((K, K))
    D1 = np.empty(K)
    Bm = np.empty((K, n))
    phid = np.empty(K)
    hvec = np.empty(K)
    dD1 = np.empty((n, K))
    num = np.empty(n)
    for b in range(N):
        ps = psi0[b]
        phi_out[b, 0] = ps + alpha
        acc = 0.0
        for k in range(n):
            acc += theta[b, k]
            phi_out[b, k + 1] = acc + ps
        for k in range(K):
            e[k, 0] = math.cos(phi_out[b, k])
            e[k, 1] = math.sin(phi_out[b, k])
        for p in range(P):
            sx = 0.0
            sy = 0.0
            for k in range(K):
                sx += W[p, k] * e[k, 0]
                sy += W[p, k] * e[k, 1]
            points[b, p, 0] = sx
            points[b, p, 1] = sy
            for j in range(n):
                sx = 0.0
                sy = 0.0
                for k in range(K):
                    w = W[p, k] * S[k, j]
                    sx += w * -e[k, 1]
                    sy += w * e[k, 0]
                dpoints[b, p, 0, j] = sx
                dpoints[b, p, 1, j] = sy
        c0 = math.cos(ps)
        s0 = math.sin(ps)
        for i in range(4):
            corners[b, i, 0] = points[b, 0, 0] + (c0 * bl[i, 0] - s0 * bl[i, 1])
            corners[b, i, 1] = points[b, 0, 1] + (s0 * bl[i, 0] + c0 * bl[i, 1])
        if not (dyn or want_a or want_da):
            continue
        for k in range(K):
            for l in range(K):
                dphi = phi_out[b, k] - phi_out[b, l]
                D[k, l] = G[k, l] * math.cos(dphi) + (Idiag[k] if k == l else 0.0)
                GS[k, l] = G[k, l] * math.sin(dphi)
        den = 0.0
        for l in range(K):
            s = 0.0
            for k in range(K):
                s += D[k, l]
            D1[l] = s
            den += s
        for j in range(n):
            s = 0.0
            for l in range(K):
                s += D1[l] * S[l, j]
            num[j] = s
            a_out[b, j] = -s / den
        if dyn:
            for k in range(K):
                for j in range(n):
                    Bm[k, j] = S[k, j] + a_out[b, j]
            for i in range(n):
                for j in range(n):
                    s = 0.0
                    for k in range(K):
                        for l in range(K):
                            s += Bm[k, i] * D[k, l] * Bm[l, j]
                    H_out[b, i, j] = s
            for k in range(K):
                s = 0.0
                for j in range(n):
                    s += Bm[k, j] * theta_dot[b, j]
                phid[k] = s
            for k in range(K):
                s = 0.0
                for l in range(K):
                    s += GS[k, l] * (phid[l] * phid[l])
                hvec[k] = s
            for i in range(n):
                s = 0.0
                for k in range(K):
                    s += Bm[k, i] * hvec[k]
                c_out[b, i] = s
        if want_da:
            # dD[m, k, l] = -GS[k, l] (S[k, m] - S[l, m]); dD1[m, l] = sum_k dD[m, k, l]
            for m in range(n):
                for l in range(K):
                    s = 0.0
                    for k in range(K):
                        s += -GS[k, l] * (S[k, m] - S[l, m])
                    dD1[m, l] = s
            for m in range(n):
                dden = 0.0
                for l in range(K):
                    dden += dD1[m, l]
                q = dden / (den * den)
                for i in range(n):
                    s = 0.0
                    for l in range(K):
                        s += dD1[m, l] * S[l, i]
                    da_out[b, i, m] = -s / den + num[i] * q


def _flat(x, shape: tuple, flat: tuple) -> np.ndarray:
    """``x`` broadcast to ``shape``, as a C-contiguous float array of shape ``flat`` (no copy when
    it already is one: np.broadcast_to costs more than the kernels' work at these sizes)."""
    x = np.asarray(x, float)
    if x.shape != shape:
        x = np.broadcast_to(x, shape)
    return np.ascontiguousarray(x).reshape(flat)


def evaluate(bm, theta: np.ndarray, theta_dot: np.ndarray, psi0: np.ndarray, dynamics: bool = True,
             da: bool = False, with_a: bool = False) -> dict:
    """``bm.evaluate(...)`` (``BarycentricModel``, same arguments and keys) by the compiled kernel.

    theta, theta_dot : (..., n) [rad, rad/s]; psi0 : (...) [rad].
    """
    theta = np.asarray(theta, float)
    n = theta.shape[-1]
    batch = theta.shape[:-1]
    th = _flat(theta, theta.shape, (-1, n))
    thd = _flat(theta_dot, theta.shape, (-1, n))
    ps = _flat(psi0, batch, (-1,))
    N = th.shape[0]
    P = bm.W.shape[0]
    want_a = bool(dynamics or da or with_a)
    points = np.empty((N, P, 2))
    dpoints = np.empty((N, P, 2, n))
    corners = np.empty((N, 4, 2))
    phi = np.empty((N, n + 1))
    a = np.empty((N, n) if want_a else (0, n))
    H = np.empty((N, n, n) if dynamics else (0, n, n))
    c = np.empty((N, n) if dynamics else (0, n))
    dA = np.empty((N, n, n) if da else (0, n, n))
    _evaluate_kernel(bm.W, bm.S, bm.G, bm.Idiag, float(bm.alpha), bm.base_local, th, thd, ps,
                     bool(dynamics), want_a, bool(da), points, dpoints, corners, phi, a, H, c, dA)
    out = {'points': points.reshape(batch + (P, 2)), 'dpoints': dpoints.reshape(batch + (P, 2, n)),
           'corners': corners.reshape(batch + (4, 2)), 'phi': phi.reshape(batch + (n + 1,))}
    if want_a:
        out['a'] = a.reshape(batch + (n,))
    if dynamics:
        out['H'] = H.reshape(batch + (n, n))
        out['c'] = c.reshape(batch + (n,))
    if da:
        out['da'] = dA.reshape(batch + (n, n))
    return out


@jit
def _clearance_kernel(pts0, dpts0, cor0, a, psi, obst, d, nv, Pt, dd_dth, dd_dpsi, jg):
    N, m = obst.shape[0], obst.shape[1]
    n = dpts0.shape[3]
    nv_ = n + 6                       # points (n+2), corners (4)
    px = np.empty(nv_)
    py = np.empty(nv_)
    dpx = np.empty((n + 2, n))
    dpy = np.empty((n + 2, n))
    nseg = n + 4
    ax = np.empty(nseg)
    ay = np.empty(nseg)
    abx = np.empty(nseg)
    aby = np.empty(nseg)
    for b in range(N):
        c = math.cos(psi[b])
        s = math.sin(psi[b])
        for i in range(n + 2):
            vx, vy = pts0[b, i, 0], pts0[b, i, 1]
            px[i] = c * vx - s * vy
            py[i] = s * vx + c * vy
            for j in range(n):
                dx, dy = dpts0[b, i, 0, j], dpts0[b, i, 1, j]
                dpx[i, j] = c * dx - s * dy
                dpy[i, j] = s * dx + c * dy
        for i in range(4):
            vx, vy = cor0[b, i, 0], cor0[b, i, 1]
            px[n + 2 + i] = c * vx - s * vy
            py[n + 2 + i] = s * vx + c * vy
        # segments: links k = 1..n (points k .. k+1), then the base edges (corner i .. i+1)
        for k in range(nseg):
            if k < n:
                ia, ib = k + 1, k + 2
            else:
                ia = n + 2 + (k - n)
                ib = n + 2 + ((k - n + 1) % 4)
            ax[k] = px[ia]
            ay[k] = py[ia]
            abx[k] = px[ib] - px[ia]
            aby[k] = py[ib] - py[ia]
        for o in range(m):
            ox, oy, rad = obst[b, o, 0], obst[b, o, 1], obst[b, o, 2]
            best = np.inf
            kb = -1
            cmin = np.inf
            bt = 0.0
            bPx = 0.0
            bPy = 0.0
            bex = 0.0
            bey = 0.0
            bdist = 0.0
            for k in range(nseg):
                wx = ox - ax[k]
                wy = oy - ay[k]
                den = abx[k] * abx[k] + aby[k] * aby[k]
                num = wx * abx[k] + wy * aby[k]
                t = num / den if den > 0 else 0.0
                t = min(max(t, 0.0), 1.0) if t == t else t          # np.clip keeps NaN
                Px = ax[k] + t * abx[k]
                Py = ay[k] + t * aby[k]
                ex = ox - Px
                ey = oy - Py
                dist = math.sqrt(ex * ex + ey * ey)
                if k < n:
                    sc = max(dist, 1e-12)
                    nx = ex / sc
                    ny = ey / sc
                    d[b, o, k] = dist - rad
                    nv[b, o, k, 0] = nx
                    nv[b, o, k, 1] = ny
                    Pt[b, o, k, 0] = Px
                    Pt[b, o, k, 1] = Py
                    dd_dpsi[b, o, k] = -(nx * -Py + ny * Px)
                    for j in range(n):
                        gx = (1.0 - t) * dpx[k + 1, j] + t * dpx[k + 2, j]
                        gy = (1.0 - t) * dpy[k + 1, j] + t * dpy[k + 2, j]
                        dd_dth[b, o, k, j] = -(nx * gx + ny * gy)
                        jg[b, o, k, 0, j] = gx + -Py * a[b, j]
                        jg[b, o, k, 1, j] = gy + Px * a[b, j]
                else:
                    # np.argmin: the first minimum (a NaN wins)
                    if kb < 0 or dist < best or (dist != dist and best == best):
                        best, kb = dist, k
                        bt, bPx, bPy, bex, bey, bdist = t, Px, Py, ex, ey, dist
                    cr = abx[k] * wy - aby[k] * wx
                    if cr != cr or cmin != cmin:
                        cmin = np.nan
                    elif cr < cmin:
                        cmin = cr
            inside = cmin >= 0.0
            sc = max(bdist, 1e-12)
            nx = bex / sc
            ny = bey / sc
            if inside:
                d[b, o, n] = -bdist - rad
                nx, ny = -nx, -ny
            else:
                d[b, o, n] = bdist - rad
            nv[b, o, n, 0] = nx
            nv[b, o, n, 1] = ny
            Pt[b, o, n, 0] = bPx
            Pt[b, o, n, 1] = bPy
            dd_dpsi[b, o, n] = -(nx * -bPy + ny * bPx)
            for j in range(n):
                gx = dpx[0, j]
                gy = dpy[0, j]
                dd_dth[b, o, n, j] = -(nx * gx + ny * gy)
                jg[b, o, n, 0, j] = gx + -bPy * a[b, j]
                jg[b, o, n, 1, j] = gy + bPx * a[b, j]


def clearances(ev: dict, psi: np.ndarray, obstacles: np.ndarray) -> BodyClearance:
    """``dampers.clearances`` (same arguments, same ``BodyClearance``) by the compiled kernel.

    ev : ``points`` (..., n+2, 2), ``dpoints`` (..., n+2, 2, n), ``corners`` (..., 4, 2), ``a``
    (..., n) at psi0 = 0; psi : (...) [rad]; obstacles : (..., m, 3) centre [m] and radius [m].
    """
    pts0 = np.asarray(ev['points'], float)
    n = pts0.shape[-2] - 2
    batch = pts0.shape[:-2]
    obstacles = np.asarray(obstacles, float)
    m = obstacles.shape[-2]
    B = n + 1
    pts = np.ascontiguousarray(pts0.reshape((-1, n + 2, 2)))
    N = pts.shape[0]
    dpts = np.ascontiguousarray(np.asarray(ev['dpoints'], float).reshape((N, n + 2, 2, n)))
    cor = np.ascontiguousarray(np.asarray(ev['corners'], float).reshape((N, 4, 2)))
    a = _flat(ev['a'], batch + (n,), (N, n))
    ps = _flat(psi, batch, (N,))
    ob = _flat(obstacles, batch + (m, 3), (N, m, 3))
    d = np.empty((N, m, B))
    nv = np.empty((N, m, B, 2))
    P = np.empty((N, m, B, 2))
    dd_dth = np.empty((N, m, B, n))
    dd_dpsi = np.empty((N, m, B))
    jg = np.empty((N, m, B, 2, n))
    _clearance_kernel(pts, dpts, cor, a, ps, ob, d, nv, P, dd_dth, dd_dpsi, jg)
    sh = batch + (m, B)
    return BodyClearance(d.reshape(sh), nv.reshape(sh + (2,)), P.reshape(sh + (2,)),
                         dd_dth.reshape(sh + (n,)), dd_dpsi.reshape(sh), jg.reshape(sh + (2, n)))


@jit
def _damper_row_kernel(jk, om, bb, s1, thd, vo, nrm, jg, d, dd_dth, dd_dpsi, pn, pj, Dpsi, xi_e, D_e, a_brk,
                       use_brk, d_u, h, eps, out_x, d_out, ddot_out, gain_out, brk_out):
    r_n = jk.shape[0]
    n = thd.shape[1]
    Np = Dpsi.shape[0]
    nX = Dpsi.shape[2]
    cap = 0.5 / h
    for r in range(r_n):
        j, o, b = jk[r], om[r], bb[r]
        # d_dot = nv^T (v_o - J_g theta_dot) at the nominal, and at the n theta- and the psi-perturbed states
        ddot = nrm[j, o, b, 0] * vo[o, 0] + nrm[j, o, b, 1] * vo[o, 1]
        s = 0.0
        for k in range(n):
            s += (nrm[j, o, b, 0] * jg[j, o, b, 0, k] + nrm[j, o, b, 1] * jg[j, o, b, 1, k]) * thd[r, k]
        ddot = ddot - s
        gain = xi_e[o] / D_e[o, b]
        dr = d[j, o, b]
        brk = False
        if use_brk:
            g = dr - d_u
            kb = math.sqrt(2.0 * a_brk[o, b] / max(g, 1e-12))
            kb = min(kb, cap)
            brk = kb >= gain
            gain = max(gain, kb)
        # psi-perturbed state (batch index n)
        q = pn[j, n, o, b, 0] * vo[o, 0] + pn[j, n, o, b, 1] * vo[o, 1]
        s = 0.0
        for x in range(2):
            for k in range(n):
                s += pn[j, n, o, b, x] * pj[j, n, o, b, x, k] * thd[r, k]
        dpsi = ((q - s) - ddot) / eps
        i = s1[r]
        ddp = dd_dpsi[j, o, b]
        # row . dX = gain dd/dX - nJ (theta_dot_i slot) + d d_dot / d psi_i Dpsi_i + d d_dot / d theta_i
        for t in range(Np):
            for x in range(nX):
                dv = ddp * Dpsi[i, t, x]
                out_x[r_n + r, t * nX + x] = dv
                out_x[r, t * nX + x] = gain * dv + dpsi * Dpsi[i, t, x]
        for k in range(n):
            dv = out_x[r_n + r, i * nX + k] + dd_dth[j, o, b, k]
            out_x[r_n + r, i * nX + k] = dv
            # theta_k-perturbed state (batch index k)
            q = pn[j, k, o, b, 0] * vo[o, 0] + pn[j, k, o, b, 1] * vo[o, 1]
            s = 0.0
            for x in range(2):
                for kk in range(n):
                    s += pn[j, k, o, b, x] * pj[j, k, o, b, x, kk] * thd[r, kk]
            dth = ((q - s) - ddot) / eps
            out_x[r, i * nX + k] = gain * dv + dpsi * Dpsi[i, i, k] + dth
            nJ = nrm[j, o, b, 0] * jg[j, o, b, 0, k] + nrm[j, o, b, 1] * jg[j, o, b, 1, k]
            out_x[r, i * nX + n + k] = out_x[r, i * nX + n + k] - nJ
        d_out[r] = dr
        ddot_out[r] = ddot
        gain_out[r] = gain
        brk_out[r] = brk


def damper_rows(jk, om, bb, s1, thd, vo, cl: BodyClearance, clb: BodyClearance, Dpsi, xi_e, D_e, a_brk,
                d_u: float, h: float, eps: float):
    """The per-row arithmetic of ``NmpcController._active_damper_rows`` in one compiled loop.

    Rows ``r`` = (damper step ``jk``, obstacle ``om``, body ``bb``) index ``cl`` (nk, ma, B, ...);
    ``clb`` the clearances at the states perturbed by ``eps`` in theta_1..n and psi (nk, n+1, ma, B,
    ...); ``s1`` (r,) the horizon index of the row's state, ``thd`` (r, n) its joint rates, ``vo``
    (ma, 2) the obstacle velocities; ``Dpsi`` (Np, Np, 2n); ``xi_e`` (ma,), ``D_e`` (ma, B), ``a_brk``
    (ma, B) or None (constant gain). Returns ``(X, d, ddot, gain, braking)``: ``X`` (2r, Np 2n)
    stacks the rows' gradients in the stacked state (the row, then the clearance gradient
    ``d d / d X``), ``d`` the nominal clearances, ``ddot`` the nominal d_dot, ``gain`` and
    ``braking`` as in the numpy path.
    """
    r = jk.size
    Np, nX = Dpsi.shape[0], Dpsi.shape[2]
    out = np.empty((2 * r, Np * nX))
    d = np.empty(r)
    ddot = np.empty(r)
    gain = np.empty(r)
    brk = np.empty(r, np.bool_)
    use = a_brk is not None
    ab = np.ascontiguousarray(a_brk, float) if use else np.zeros((1, 1))
    jk, om, bb, s1 = (np.ascontiguousarray(x, np.int64) for x in (jk, om, bb, s1))   # np.nonzero gives strided views
    _damper_row_kernel(jk, om, bb, s1, np.ascontiguousarray(thd), np.ascontiguousarray(vo),
                       np.ascontiguousarray(cl.normal), np.ascontiguousarray(cl.jg), np.ascontiguousarray(cl.d),
                       np.ascontiguousarray(cl.dd_dtheta), np.ascontiguousarray(cl.dd_dpsi),
                       clb.normal, clb.jg, np.ascontiguousarray(Dpsi), np.ascontiguousarray(xi_e, float),
                       np.ascontiguousarray(D_e, float), ab, use, float(d_u), float(h), float(eps),
                       out, d, ddot, gain, brk)
    return out, d, ddot, gain, brk


@jit
def _nan_max(x, y):
    """np.maximum of two floats (a NaN wins)."""
    if x != x or y != y:
        return np.nan
    return x if x >= y else y


@jit
def _nan_min(x, y):
    """np.minimum of two floats (a NaN wins)."""
    if x != x or y != y:
        return np.nan
    return x if x <= y else y


@jit
def _damper_prepare_kernel(pts, dpts, cor, a, H, cc, psi_all, offset, obs, steps, h, n_obs, want_stop, tau_max,
                           share, floor):
    n = dpts.shape[3]
    B = n + 1
    m = obs.shape[0]
    nd = steps.shape[0]
    # nearest obstacles first (clearance at the current state), at most n_obs (one needs no ordering)
    if m > 1:
        ob0 = np.empty((1, m, 3))
        for o in range(m):
            ob0[0, o, 0] = obs[o, 0] - offset[0]
            ob0[0, o, 1] = obs[o, 1] - offset[1]
            ob0[0, o, 2] = obs[o, 4]
        d0 = np.empty((1, m, B))
        _clearance_kernel(pts[0:1], dpts[0:1], cor[0:1], a[0:1], psi_all[0:1], ob0, d0, np.empty((1, m, B, 2)),
                          np.empty((1, m, B, 2)), np.empty((1, m, B, n)), np.empty((1, m, B)),
                          np.empty((1, m, B, 2, n)))
        key = np.empty(m)
        for o in range(m):
            v = d0[0, o, 0]
            for b in range(1, B):
                v = _nan_min(v, d0[0, o, b])
            key[o] = v
        order = np.argsort(key, kind='mergesort')
        mm = min(m, n_obs)
        obs_s = np.empty((mm, 5))
        for i in range(mm):
            for f in range(5):
                obs_s[i, f] = obs[order[i], f]
    else:
        mm = m
        obs_s = obs.copy()
    # obstacle centres at the damper steps (constant velocity), in the CoM frame; the nominal there
    ob = np.empty((nd, mm, 3))
    for k in range(nd):
        tj = steps[k] * h
        for o in range(mm):
            ob[k, o, 0] = (obs_s[o, 0] + tj * obs_s[o, 2]) - offset[0]
            ob[k, o, 1] = (obs_s[o, 1] + tj * obs_s[o, 3]) - offset[1]
            ob[k, o, 2] = obs_s[o, 4]
    d = np.empty((nd, mm, B))
    nv = np.empty((nd, mm, B, 2))
    Pt = np.empty((nd, mm, B, 2))
    dd_dth = np.empty((nd, mm, B, n))
    dd_dpsi = np.empty((nd, mm, B))
    jg = np.empty((nd, mm, B, 2, n))
    _clearance_kernel(pts[steps], dpts[steps], cor[steps], a[steps], psi_all[steps], ob, d, nv, Pt, dd_dth,
                      dd_dpsi, jg)
    nJ = np.empty((mm, B, n))
    cap = np.empty((mm, B))
    if want_stop:
        s0 = steps[0]
        _stopping_kernel(H[s0], cc[s0], nv[0], jg[0], tau_max, share, floor, nJ, cap)
    return obs_s, ob, d, nv, Pt, dd_dth, dd_dpsi, jg, nJ, cap


def damper_prepare(ev: dict, psi_all, offset, obs, steps, h: float, n_obs: int, want_stop: bool, tau_max,
                   share: float, floor: float):
    """The first half of ``NmpcController._dampers`` in one compiled call: the nearest ``n_obs`` obstacles
    first (``obs`` (m, 5); more than one: stable order of their clearance at the current state), their
    centres ``ob`` (nd, mm, 3) at the damper ``steps`` in the CoM frame, the clearances there
    (``BodyClearance`` (nd, mm, B, ...)) and, with ``want_stop``, the generalized normal Jacobian ``nJ`` (mm,
    B, n) and the torque-limited deceleration ``cap`` (mm, B) of ``stopping_distance`` at ``steps[0]``.
    Returns ``(obs_sorted, ob, cl, nJ, cap)``; the closing speed stays numpy's (``stopping_distance``)."""
    obs_s, ob, d, nv, Pt, dd_dth, dd_dpsi, jg, nJ, cap = _damper_prepare_kernel(
        ev['points'], ev['dpoints'], ev['corners'], ev['a'], ev['H'], ev['c'], psi_all, offset, obs, steps,
        float(h), int(n_obs), bool(want_stop), tau_max, float(share), float(floor))
    return obs_s, ob, BodyClearance(d, nv, Pt, dd_dth, dd_dpsi, jg), nJ, cap


@jit
def _damper_select_kernel(W, S, G, Idiag, alpha, bl, X, pts, dpts, cor, a, psi_all, steps, Dpsi, obs, ob, d, nv,
                          dd_dth, dd_dpsi, jg, stop, cap, stop_act, use_brk, xi, closing_gain, d_if, brake_accel,
                          braking_share, d_u, h, eps, d_sr, brk_hard, w_hard, w_soft, rows_start):
    nd, m, B = d.shape
    n = B - 1
    P = pts.shape[1]
    # damper gain xi_e / D_e and activation distance D_e of every (obstacle, body) pair
    xi_e = np.empty(m)
    D_e = np.empty((m, B))
    a_brk = np.empty((m, B))
    for o in range(m):
        speed = math.sqrt(obs[o, 2] * obs[o, 2] + obs[o, 3] * obs[o, 3])
        xi_e[o] = _nan_max(xi, closing_gain * speed)
        de = _nan_max(d_if - d_u, (xi_e[o] * xi_e[o]) / brake_accel)
        for b in range(B):
            D_e[o, b] = _nan_max(de, stop[o, b]) if stop_act else de
            if use_brk:
                a_brk[o, b] = braking_share * _nan_min(brake_accel, cap[o, b])
    # the active rows, the smallest clearance of all and of the inactive ones
    act = np.zeros((nd, m, B), np.bool_)
    dmin = np.inf
    rest = np.inf
    any_rest = False
    act_o = np.zeros(m, np.bool_)
    act_k = np.zeros(nd, np.bool_)
    for k in range(nd):
        for o in range(m):
            for b in range(B):
                v = d[k, o, b]
                dmin = _nan_min(dmin, v)
                if v <= d_u + D_e[o, b]:
                    act[k, o, b] = True
                    act_o[o] = True
                    act_k[k] = True
                else:
                    rest = _nan_min(rest, v)
                    any_rest = True
    ks = np.flatnonzero(act_k)
    oa = np.flatnonzero(act_o)
    nk, ma = ks.size, oa.size
    r = 0
    for k in range(nd):
        for o in range(m):
            for b in range(B):
                if act[k, o, b]:
                    r += 1
    nX = Dpsi.shape[2]
    Np = Dpsi.shape[0]
    X2 = np.empty((2 * r, Np * nX))
    const = np.empty(r)
    d_r = np.empty(r)
    brk = np.empty(r, np.bool_)
    rows = np.empty(r, np.int64)
    pairs = np.empty(r, np.int64)
    if r == 0:
        return X2, const, d_r, brk, rows, pairs, np.empty(r, np.int64), np.empty(r), dmin, rest, any_rest
    # the model at the n theta-perturbed states of each active step (forward differences of d_dot)
    Nb = nk * (n + 1)
    Ne = nk * n
    thp = np.empty((Ne, n))
    for kk in range(nk):
        s = steps[ks[kk]]
        for p in range(n):
            for j in range(n):
                thp[kk * n + p, j] = X[s, j] + eps * (1.0 if p == j else 0.0)
    zt = np.zeros((Ne, n))
    ppts = np.empty((Ne, P, 2))
    pdpts = np.empty((Ne, P, 2, n))
    pcor = np.empty((Ne, 4, 2))
    pa = np.empty((Ne, n))
    _evaluate_kernel(W, S, G, Idiag, alpha, bl, thp, zt, np.zeros(Ne), False, True, False, ppts, pdpts, pcor,
                     np.empty((Ne, n + 1)), pa, np.empty((0, n, n)), np.empty((0, n)), np.empty((0, n, n)))
    # batch p = [theta_1..n perturbed, psi perturbed (the nominal point)] of each active step
    bpts = np.empty((Nb, P, 2))
    bdpts = np.empty((Nb, P, 2, n))
    bcor = np.empty((Nb, 4, 2))
    ba = np.empty((Nb, n))
    bpsi = np.empty(Nb)
    bob = np.empty((Nb, ma, 3))
    for kk in range(nk):
        k = ks[kk]
        s = steps[k]
        for p in range(n + 1):
            i = kk * (n + 1) + p
            src = kk * n + p
            for q in range(P):
                for x in range(2):
                    bpts[i, q, x] = ppts[src, q, x] if p < n else pts[s, q, x]
                    for j in range(n):
                        bdpts[i, q, x, j] = pdpts[src, q, x, j] if p < n else dpts[s, q, x, j]
            for q in range(4):
                for x in range(2):
                    bcor[i, q, x] = pcor[src, q, x] if p < n else cor[s, q, x]
            for j in range(n):
                ba[i, j] = pa[src, j] if p < n else a[s, j]
            bpsi[i] = psi_all[s] if p < n else psi_all[s] + eps
            for oo in range(ma):
                for x in range(3):
                    bob[i, oo, x] = ob[k, oa[oo], x]
    cd = np.empty((Nb, ma, B))
    cnv = np.empty((Nb, ma, B, 2))
    cjg = np.empty((Nb, ma, B, 2, n))
    _clearance_kernel(bpts, bdpts, bcor, ba, bpsi, bob, cd, cnv, np.empty((Nb, ma, B, 2)), np.empty((Nb, ma, B, n)),
                      np.empty((Nb, ma, B)), cjg)
    pn = cnv.reshape((nk, n + 1, ma, B, 2))
    pj = cjg.reshape((nk, n + 1, ma, B, 2, n))
    # the active sub-block (steps ks, obstacles oa) and its rows in np.nonzero's order
    snrm = np.empty((nk, ma, B, 2))
    sjg = np.empty((nk, ma, B, 2, n))
    sd = np.empty((nk, ma, B))
    sdth = np.empty((nk, ma, B, n))
    sdpsi = np.empty((nk, ma, B))
    vo = np.empty((ma, 2))
    sxi = np.empty(ma)
    sDe = np.empty((ma, B))
    sab = np.empty((ma, B))
    for oo in range(ma):
        o = oa[oo]
        vo[oo, 0] = obs[o, 2]
        vo[oo, 1] = obs[o, 3]
        sxi[oo] = xi_e[o]
        for b in range(B):
            sDe[oo, b] = D_e[o, b]
            sab[oo, b] = a_brk[o, b]
    jk = np.empty(r, np.int64)
    om = np.empty(r, np.int64)
    bb = np.empty(r, np.int64)
    s1 = np.empty(r, np.int64)
    thd = np.empty((r, n))
    i = 0
    for kk in range(nk):
        k = ks[kk]
        for oo in range(ma):
            o = oa[oo]
            for b in range(B):
                for x in range(2):
                    snrm[kk, oo, b, x] = nv[k, o, b, x]
                    for j in range(n):
                        sjg[kk, oo, b, x, j] = jg[k, o, b, x, j]
                sd[kk, oo, b] = d[k, o, b]
                for j in range(n):
                    sdth[kk, oo, b, j] = dd_dth[k, o, b, j]
                sdpsi[kk, oo, b] = dd_dpsi[k, o, b]
                if act[k, o, b]:
                    jk[i], om[i], bb[i] = kk, oo, b
                    s1[i] = steps[k] - 1
                    for j in range(n):
                        thd[i, j] = X[steps[k], n + j]
                    rows[i] = rows_start + (o * B + b) * nd + k
                    pairs[i] = o * B + b
                    i += 1
    gain = np.empty(r)
    ddot = np.empty(r)
    _damper_row_kernel(jk, om, bb, s1, thd, vo, snrm, sjg, sd, sdth, sdpsi, pn, pj, Dpsi, sxi, sDe, sab, use_brk,
                       d_u, h, eps, X2, d_r, ddot, gain, brk)
    for i in range(r):
        const[i] = ddot[i] + gain[i] * (d_r[i] - d_u)
    perm = np.argsort(rows)
    w = np.empty(r)
    for i in range(r):
        t = perm[i]
        hard = d_r[t] <= d_sr
        if brk_hard:
            hard = hard or brk[t]
        w[i] = w_hard if hard else w_soft
    return X2, const, d_r, brk, rows, pairs, perm, w, dmin, rest, any_rest


def damper_select(bm, X, ev: dict, psi_all, steps, Dpsi, obs, ob, cl: BodyClearance, stop, cap, c, d_u: float,
                  eps: float, rows_start: int):
    """The second half of ``NmpcController._dampers`` (with ``_active_damper_rows``) in one compiled
    call, from ``damper_prepare``'s sorted obstacles ``obs``, centres ``ob`` and clearances ``cl`` and the
    stopping distance ``stop`` / deceleration ``cap`` (mm, B): the activation (``D_e``), the active rows
    (np.nonzero's order over (step, obstacle, body)), the model and the clearances at the n theta- and
    the psi-perturbed states of each active step, the rows' gradients (``damper_rows``), ``const``
    (``d_dot + gain (d - d_u)``), the layout order ``perm`` and the slack weights in that order.
    Returns ``(X2, const, d, braking, rows, pairs, perm, weight, dmin, rest, any_rest)`` (``rest`` the
    smallest clearance of the inactive rows, ``any_rest`` whether there is one)."""
    return _damper_select_kernel(
        bm.W, bm.S, bm.G, bm.Idiag, float(bm.alpha), bm.base_local, X, ev['points'], ev['dpoints'],
        ev['corners'], ev['a'], psi_all, steps, Dpsi, obs, ob, cl.d, cl.normal, cl.dd_dtheta, cl.dd_dpsi, cl.jg,
        stop, cap, bool(c.stopping_activation), bool(c.damper_braking), float(c.xi), float(c.closing_gain),
        float(c.d_if), float(c.brake_accel), float(c.braking_share), float(d_u), float(c.h), float(eps),
        float(c.d_sr), bool(c.braking_rows_hard), float(c.slack_weight_hard), float(c.slack_weight_soft),
        int(rows_start))


@jit
def _reference_hits_kernel(R, obs, h, clearance, reach):
    Np = R.shape[0]
    for i in range(obs.shape[0]):
        L = (obs[i, 4] + clearance) * reach
        L2 = L * L * (1.0 + 1e-9)
        for j in range(Np):
            tj = h * (j + 1)
            dx = R[j, 0] - (obs[i, 0] + tj * obs[i, 2])
            dy = R[j, 1] - (obs[i, 1] + tj * obs[i, 3])
            d2 = dx * dx + dy * dy
            if not d2 >= L2:                 # also a NaN: let the numpy code decide
                return True
    return False


def reference_hits(R, obs, h: float, clearance: float, slope: float) -> bool:
    """Whether ``mpc.shape_reference`` can move any point of ``R`` (Np, 2): True when a point lies inside
    (or within 1e-9 relative of) an obstacle's region ``|r_j - c_j| < (radius + clearance) sqrt(1 +
    1 / slope^2)`` (its first test, every obstacle ``obs`` (m, 5) at ``c_j = p + j h v``). Conservative:
    False only where that test finds nothing, so the controller skips ``shape_reference`` exactly
    when it would move no point."""
    S = float(slope)
    iS = 1.0 / S if math.isfinite(S) else 0.0
    return bool(_reference_hits_kernel(np.ascontiguousarray(R, float), np.ascontiguousarray(obs, float), float(h),
                                       float(clearance), math.sqrt(1.0 + iS * iS)))


@jit
def _torque_rows_kernel(Hall, call, ts, Psi_t, u_prev, A_tau, base):
    nt, n, n_u = Psi_t.shape
    Hj = np.empty((n, n))
    for t in range(nt):
        j = ts[t]
        for a_ in range(n):
            for b in range(n):
                Hj[a_, b] = 0.5 * (Hall[j, a_, b] + Hall[j + 1, a_, b])
        for a_ in range(n):
            for k in range(n_u):
                s = 0.0
                for b in range(n):
                    s += Hj[a_, b] * Psi_t[t, b, k]
                A_tau[t * n + a_, k] = s
            s = 0.0
            for b in range(n):
                s += Hj[a_, b] * u_prev[b]
            base[t * n + a_] = s + 0.5 * (call[j, a_] + call[j + 1, a_])


def torque_rows(H, c, ts, Psi_t, u_prev):
    """The torque rows of ``NmpcController._constraints`` (relinearised): ``A_tau`` (nt n, n_u) =
    ``Hbar_j Psi_j`` and ``base`` (nt n,) = ``Hbar_j u_prev + cbar_j`` with ``Hbar_j``, ``cbar_j`` the means
    of H, c (Np+1, ...) at the ends of the torque steps ``ts`` (nt,); the sums in numpy's einsum order."""
    nt, n, n_u = Psi_t.shape
    A_tau = np.empty((nt * n, n_u))
    base = np.empty(nt * n)
    _torque_rows_kernel(H, c, ts, Psi_t, np.ascontiguousarray(u_prev, float), A_tau, base)
    return A_tau, base


@jit
def _seed_rows_kernel(rows, start, nd, dense, stride, out):
    r = rows.size
    k0 = 0
    for i in range(r):
        rel = rows[i] - start
        pair, k = rel // nd, rel % nd
        if i == 0 or pair != (rows[i - 1] - start) // nd:
            k0 = k                                   # the pair's first row
        end = i == r - 1 or (rows[i + 1] - start) // nd != pair
        kk = k - k0
        out[i] = kk < dense or kk % stride == 0 or end


def seed_rows(rows, start: int, nd: int, dense: int, stride: int) -> np.ndarray:
    """``qp.QpLayout.seed_damper_rows`` (its numpy code is the reference) in one compiled loop: (r,) bool."""
    out = np.empty(rows.size, np.bool_)
    _seed_rows_kernel(np.ascontiguousarray(rows, np.int64), int(start), int(nd), int(dense), int(stride), out)
    return out


@jit
def _linearise_kernel(a, da, thd, pe, dpe, p00, psi, q01, h, wmask, psi_all, Dpsi, offset, ee, Cy):
    Np1, n = a.shape
    Np = Np1 - 1
    nX = 2 * n
    # psi along the horizon: trapezoid of psi_dot = a . theta_dot
    prev = 0.0
    for i in range(n):
        prev += a[0, i] * thd[0, i]
    acc = 0.0
    psi_all[0] = psi
    for j in range(1, Np1):
        rate = 0.0
        for i in range(n):
            rate += a[j, i] * thd[j, i]
        acc += 0.5 * h * (prev + rate)
        psi_all[j] = acc + psi
        prev = rate
    c0, s0 = math.cos(psi), math.sin(psi)
    offset[0] = q01[0] - (c0 * p00[0] - s0 * p00[1])
    offset[1] = q01[1] - (s0 * p00[0] + c0 * p00[1])
    # d rate_i / d x_i, then d psi_j / d x_i = w_ji r_i
    rv = np.empty((Np, nX))
    for i in range(Np):
        for m in range(n):
            s = 0.0
            for k in range(n):
                s += da[i + 1, k, m] * thd[i + 1, k]
            rv[i, m] = s
            rv[i, n + m] = a[i + 1, m]
    for j in range(Np):
        for i in range(Np):
            for x in range(nX):
                Dpsi[j, i, x] = wmask[j, i] * rv[i, x]
    for j in range(Np1):
        c, s = math.cos(psi_all[j]), math.sin(psi_all[j])
        ee[j, 0] = (c * pe[j, 0] - s * pe[j, 1]) + offset[0]
        ee[j, 1] = (s * pe[j, 0] + c * pe[j, 1]) + offset[1]
    # C_y: d y_j = R_j dg_j dtheta_j + perp(y_j) dpsi_j
    for j in range(Np):
        c, s = math.cos(psi_all[j + 1]), math.sin(psi_all[j + 1])
        py0 = -(ee[j + 1, 1] - offset[1])
        py1 = ee[j + 1, 0] - offset[0]
        for i in range(Np):
            for x in range(nX):
                Cy[2 * j, i * nX + x] = py0 * Dpsi[j, i, x]
                Cy[2 * j + 1, i * nX + x] = py1 * Dpsi[j, i, x]
        for k in range(n):
            dx, dy = dpe[j + 1, 0, k], dpe[j + 1, 1, k]
            Cy[2 * j, j * nX + k] += c * dx - s * dy
            Cy[2 * j + 1, j * nX + k] += s * dx + c * dy


def linearise(ev: dict, thd: np.ndarray, psi: float, q01: np.ndarray, h: float, wmask: np.ndarray):
    """The output sensitivity of ``NmpcController._linearise`` (relinearised path) in one compiled loop.

    ev : the model at the Np+1 nominal points (``points``, ``dpoints``, ``a``, ``da``); thd (Np+1, n)
    the nominal joint rates [rad/s]; psi the measured base attitude [rad]; q01 (2,) the measured base
    position [m]; h [s]; wmask (Np, Np) the trapezoid weights ``w_ji``.
    Returns ``(psi_all (Np+1,), Dpsi (Np, Np, 2n), offset (2,), ee (Np+1, 2), Cy (2 Np, Np 2n))``.
    """
    a = ev['a']
    Np1, n = a.shape
    Np = Np1 - 1
    psi_all = np.empty(Np1)
    Dpsi = np.empty((Np, Np, 2 * n))
    offset = np.empty(2)
    ee = np.empty((Np1, 2))
    Cy = np.empty((2 * Np, Np * 2 * n))
    pts = ev['points']
    _linearise_kernel(a, ev['da'], np.ascontiguousarray(thd), np.ascontiguousarray(pts[:, -1]),
                      np.ascontiguousarray(ev['dpoints'][:, -1]), np.ascontiguousarray(pts[0, 0]), float(psi),
                      np.ascontiguousarray(q01, float), float(h), wmask, psi_all, Dpsi, offset, ee, Cy)
    return psi_all, Dpsi, offset, ee, Cy


@jit
def _stopping_kernel(H, cb, nrm, jg, tau_max, share, floor, nJ_out, cap):
    m, B = nrm.shape[0], nrm.shape[1]
    n = H.shape[0]
    nJ = np.empty((n, m * B))
    for o in range(m):
        for b in range(B):
            for k in range(n):
                v = nrm[o, b, 0] * jg[o, b, 0, k] + nrm[o, b, 1] * jg[o, b, 1, k]
                nJ[k, o * B + b] = v
                nJ_out[o, b, k] = v
    g = np.linalg.solve(H, nJ)                     # (n, m B): H^-1 nJ^T (H symmetric)
    for o in range(m):
        for b in range(B):
            r = o * B + b
            s1 = 0.0
            s2 = 0.0
            for k in range(n):
                s1 += abs(g[k, r]) * tau_max[k]
                s2 += g[k, r] * cb[k]
            cap[o, b] = max(share * (s1 - abs(s2)), floor)


def stopping_distance(H, cb, normal, jg, thd, vo, tau_max, share: float, floor: float):
    """``NmpcController._stopping_distance`` (``with_cap``): ``(distance (m, B) [m], deceleration
    (m, B) [m/s^2])`` from H (n, n), c (n,), the normals (m, B, 2) and generalized Jacobians (m, B, 2,
    n) at the step, its joint rates thd (n,) and the obstacle velocities vo (m, 2). The deceleration
    (with H^-1) in one compiled loop; the closing speed ``v = nJ theta_dot - nv v_o`` stays numpy's
    (its matmul rounds differently from a plain loop, by one ulp, and the loop would then differ
    from the reference)."""
    m, B = normal.shape[0], normal.shape[1]
    nJ = np.empty((m, B, H.shape[0]))
    cap = np.empty((m, B))
    _stopping_kernel(np.ascontiguousarray(H), np.ascontiguousarray(cb), np.ascontiguousarray(normal),
                     np.ascontiguousarray(jg), tau_max, float(share), float(floor), nJ, cap)
    v = np.maximum(nJ @ thd - np.einsum('mbx,mx->mb', normal, vo), 0.0)   # -d_dot
    return v * v / cap, cap


@jit
def _assemble_kernel(P_u, q_u, A_tau, l_tau, u_tau, held_rows, held_weight, A_bnd, l_bnd, u_bnd, G, lb,
                     row_weight, slack_quadratic, n_e, damp_rows, damp_start, cols_s_start, bounds_start,
                     slack_start, P, q, A, l, u, cols, rows):
    n_u = P_u.shape[0]
    nr = G.shape[0]
    nz = n_u + n_e + nr
    nt, nb = A_tau.shape[0], A_bnd.shape[0]
    P[:, :] = 0.0
    A[:, :] = 0.0
    for i in range(n_u):
        for j in range(n_u):
            P[i, j] = P_u[i, j]
        q[i] = q_u[i]
    for i in range(n_u, n_u + n_e):
        P[i, i] = held_weight
        q[i] = 0.0
    for k in range(nr):
        i = n_u + n_e + k
        P[i, i] = slack_quadratic
        q[i] = row_weight[k]
    for r in range(nt):
        for j in range(n_u):
            A[r, j] = A_tau[r, j]
        l[r] = l_tau[r]
        u[r] = u_tau[r]
    for e in range(n_e):
        A[held_rows[e], n_u + e] = -1.0
    for r in range(nb):
        for j in range(n_u):
            A[nt + r, j] = A_bnd[r, j]
        l[nt + r] = l_bnd[r]
        u[nt + r] = u_bnd[r]
    r0 = nt + nb
    for k in range(nr):
        for j in range(n_u):
            A[r0 + k, j] = G[k, j]
        A[r0 + k, n_u + n_e + k] = 1.0
        l[r0 + k] = lb[k]
        u[r0 + k] = np.inf
        A[r0 + nr + k, n_u + n_e + k] = 1.0
        l[r0 + nr + k] = 0.0
        u[r0 + nr + k] = np.inf
    for i in range(n_u + n_e):
        cols[i] = i
    for r in range(nt):
        rows[r] = r
    for r in range(nb):
        rows[nt + r] = bounds_start + r
    for k in range(nr):
        di = damp_rows[k] - damp_start
        cols[n_u + n_e + k] = cols_s_start + di
        rows[r0 + k] = damp_rows[k]
        rows[r0 + nr + k] = slack_start + di
    # qp.is_finite_qp of the result, from the blocks (the rest is 0, +-1 or +inf): finite P, q, A; no NaN in l, u
    ok = True
    for i in range(n_u):
        ok = ok and math.isfinite(q_u[i])
        for j in range(n_u):
            ok = ok and math.isfinite(P_u[i, j])
    if n_e:
        ok = ok and math.isfinite(held_weight)
    if nr:
        ok = ok and math.isfinite(slack_quadratic)
    for k in range(nr):
        ok = ok and math.isfinite(row_weight[k]) and lb[k] == lb[k]
        for j in range(n_u):
            ok = ok and math.isfinite(G[k, j])
    for r in range(nt):
        ok = ok and l_tau[r] == l_tau[r] and u_tau[r] == u_tau[r]
        for j in range(n_u):
            ok = ok and math.isfinite(A_tau[r, j])
    for r in range(nb):
        ok = ok and l_bnd[r] == l_bnd[r] and u_bnd[r] == u_bnd[r]
        for j in range(n_u):
            ok = ok and math.isfinite(A_bnd[r, j])
    return ok


def assemble_arrays(layout, P_u, q_u, A_tau, l_tau, u_tau, held_weight, A_bnd, l_bnd, u_bnd, damp_rows, G, lb,
                    row_weight, slack_quadratic):
    """``qp.assemble``'s arrays ``(P, q, A, l, u, cols, rows)`` filled by one compiled loop (the same
    values: it only copies the blocks into place), and ``qp.is_finite_qp`` of the result (from the blocks)."""
    L = layout
    n_u, n_e = L.n_u, L.cols_e.stop - L.cols_e.start
    nr = G.shape[0]
    nz = n_u + n_e + nr
    nt, nb = A_tau.shape[0], A_bnd.shape[0]
    m = nt + nb + 2 * nr
    P = np.empty((nz, nz))
    q = np.empty(nz)
    A = np.empty((m, nz))
    l = np.empty(m)
    u = np.empty(m)
    cols = np.empty(nz, np.int64)
    rows = np.empty(m, np.int64)
    c = np.ascontiguousarray
    finite = _assemble_kernel(c(P_u), c(q_u), c(A_tau), c(l_tau), c(u_tau), c(L.held_rows, np.int64), float(held_weight),
                     c(A_bnd, float), c(l_bnd, float), c(u_bnd, float), c(G), c(lb), c(row_weight, float),
                     float(slack_quadratic), n_e, c(damp_rows, np.int64), L.rows_damp.start, L.cols_s.start,
                     L.rows_bounds.start, L.rows_slack.start, P, q, A, l, u, cols, rows)
    return P, q, A, l, u, cols, rows, bool(finite)


@jit
def _daqp_kernel(P, q, A, l, u, rows, nx, d0, r, ks, start, big, H, f, Ad, bu, bl, sense, rows_out):
    k = ks.size
    nv = k + nx
    H[:, :] = 0.0
    Ad[:, :] = 0.0
    for i in range(k):
        c = nx + ks[i]
        H[i, i] = P[c, c]
        f[i] = q[c]
        bu[i] = big
        bl[i] = 0.0
        rows_out[i] = rows[d0 + r + ks[i]]
    for i in range(nx):
        for j in range(nx):
            H[k + i, k + j] = P[i, j]
        f[k + i] = q[i]
    for g in range(d0):
        for j in range(nx):
            Ad[g, k + j] = A[g, j]
        bu[k + g] = u[g] if u[g] < big else big
        bl[k + g] = l[g] if l[g] > -big else -big
        rows_out[k + g] = rows[g]
    for i in range(k):
        g = d0 + ks[i]
        Ad[d0 + i, i] = 1.0
        for j in range(nx):
            Ad[d0 + i, k + j] = A[g, j]
        bu[k + d0 + i] = big
        bl[k + d0 + i] = l[g]
        rows_out[k + d0 + i] = rows[g]
    m = k + d0 + k
    for i in range(m):
        ri = rows_out[i]
        sense[i] = start[ri] if ri < start.size else 0
    return nv


def daqp_problem(qp, ks: np.ndarray, start: np.ndarray | None, big: float):
    """``qp.DaqpBackend``'s problem arrays ``(H, f, A, bu, bl, sense, rows)`` for the damper rows
    ``ks`` of the compact ``qp``, by one compiled loop (the same values as its numpy path: copies)."""
    nz, m = qp.P.shape[0], qp.A.shape[0]
    r = qp.slack_cols.size if qp.slack_cols is not None else 0
    nx, d0 = nz - r, m - 2 * r
    k = ks.size
    nv, mc = k + nx, 2 * k + d0
    H = np.empty((nv, nv))
    f = np.empty(nv)
    A = np.empty((d0 + k, nv))
    bu = np.empty(mc)
    bl = np.empty(mc)
    sense = np.empty(mc, np.int32)
    rows = np.empty(mc, np.int64)
    st = start if start is not None else np.zeros(0, np.int32)
    _daqp_kernel(qp.P, qp.q, qp.A, qp.l, qp.u, qp.rows, nx, d0, r, np.ascontiguousarray(ks, np.int64),
                 st, big, H, f, A, bu, bl, sense, rows)
    return H, f, A, bu, bl, sense, rows


class _WarmConfig:
    """The ``NmpcConfig`` fields ``damper_select`` reads (their types; ``warm_up``)."""
    stopping_activation = damper_braking = braking_rows_hard = True
    xi, closing_gain, d_if, brake_accel, braking_share, h, d_sr = 0.3, 1.0, 0.3, 1.0, 0.5, 0.01, 0.1
    slack_weight_hard, slack_weight_soft = 1e4, 10.0


def warm_up(bm) -> None:
    """Compile (or load from the cache) every kernel for ``bm``'s arm with the argument types the
    controller passes, so that no control step pays for it (cold, without a cache: tens of seconds
    on a loaded 2-core machine; from the cache: well under a second, docs/history)."""
    n, B = bm.n, bm.n + 1
    z = np.zeros((3, n))
    ev = evaluate(bm, z, z, np.zeros(3), dynamics=True, da=True)
    evaluate(bm, z, z, np.zeros(3), dynamics=False, with_a=True)
    obs = np.array([[[1.0, 1.0, 0.1]]] * 3)
    cl = clearances(ev, np.zeros(3), obs)
    linearise(ev, z, 0.0, np.zeros(2), 0.01, np.zeros((2, 2)))
    stopping_distance(ev['H'][0], ev['c'][0], cl.normal[0], cl.jg[0], z[0], np.zeros((1, 2)), np.ones(n), 1.0, 0.05)
    zb = np.zeros((1, n + 1, n))
    evb = evaluate(bm, zb, zb, np.zeros((1, n + 1)), dynamics=False, with_a=True)
    clb = clearances(evb, np.zeros((1, n + 1)), np.broadcast_to(obs[:1, None], (1, n + 1, 1, 3)))
    idx = np.zeros(1, np.int64)
    sub = BodyClearance(*(f[:1] for f in cl))
    damper_rows(idx, idx, idx, idx, z[:1], np.zeros((1, 2)), sub, clb, np.zeros((2, 2, 2 * n)), np.ones(1),
                np.ones((1, B)), np.ones((1, B)), 0.05, 0.01, 1e-6)
    # the controller's two damper calls (NmpcController._dampers_compiled), an obstacle on the arm: rows active
    X = np.zeros((3, 2 * n))
    Dpsi = np.zeros((2, 2, 2 * n))
    steps = np.arange(1, 3, dtype=np.int64)
    two = np.array([[0.0, 0.0, 0.0, 0.0, 0.5], [9.0, 9.0, 0.0, 0.0, 0.1]])
    obs_s, ob, clp, nJ, cap = damper_prepare(ev, np.zeros(3), np.zeros(2), two, steps, 0.01, 2, True, np.ones(n),
                                             0.5, 0.05)
    damper_select(bm, X, ev, np.zeros(3), steps, Dpsi, obs_s, ob, clp, nJ[..., 0] * 0.0, cap, _WarmConfig, 0.06,
                  1e-6, 0)
    reference_hits(np.zeros((2, 2)), two, 0.01, 0.07, 0.5)
    seed_rows(np.arange(3, dtype=np.int64), 0, 2, 2, 6)
    torque_rows(ev['H'], ev['c'], np.zeros(1, np.int64), np.zeros((1, n, 2 * n)), np.zeros(n))
    f2, f1, i1 = np.zeros((1, 1)), np.zeros(1), np.zeros(1, np.int64)
    _assemble_kernel(f2, f1, f2, f1, f1, i1, 1.0, f2, f1, f1, f2, f1, f1, 1.0, 1, i1, 0, 0, 0, 0,
                     np.zeros((3, 3)), np.zeros(3), np.zeros((4, 3)), np.zeros(4), np.zeros(4),
                     np.zeros(3, np.int64), np.zeros(4, np.int64))
    _daqp_kernel(np.zeros((3, 3)), np.zeros(3), np.zeros((4, 3)), np.zeros(4), np.zeros(4), np.zeros(4, np.int64),
                 2, 2, 1, np.zeros(1, np.int64), np.zeros(4, np.int32), 1e30, np.zeros((3, 3)), np.zeros(3),
                 np.zeros((3, 3)), np.zeros(4), np.zeros(4), np.zeros(4, np.int32), np.zeros(4, np.int64))
