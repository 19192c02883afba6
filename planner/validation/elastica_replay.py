"""Replay a tendon-tension time series in PyElastica: an independent dynamics engine (explicit
discrete Cosserat rods, position Verlet) that the product did not write, for the tracking claims
of ``seed001-paths``.

The rod: the description's backbone as a PyElastica ``CosseratRod`` of ``n_elem`` elements,
clamped at the base (z up the backbone, x at tendon angle 0, as the product's base frame), gravity
on rod and disks; disks as point masses (and rotational inertia m R^2/4, m R^2/2) added at the
nearest node / element.

Tendons: a tendon runs straight between routing points (the point at offset r(s) in the
cross-section, carried by the element's directors; ``routing_per_element`` inside each element,
plus the base and end nodes). With tension tau, routing point k gets the force
tau (u_k - u_{k-1}) (u: unit vectors of the tendon pieces), the termination point -tau u_last; each
force goes to the element's two nodes and its offset to the element as a couple (in the material
frame), so force and moment are exact: the tendon's distributed forces and couples.

What is changed from the physical rod so that explicit stepping at real time is affordable (the
tracked path takes 20 s): the axial and shear stiffness are divided by ``soften`` (default 30;
under the 1-8 N tendon loads the axial strain stays below 0.2 %; on the diagonal path's end pose
softening 100x moves the static tip by 1.4 mm, 30x by 0.6 mm, 10x by 1.0 mm against the
product's statics, so at 30x what remains is the discretisation: 0.56 mm there with 16
elements, 0.37 mm with 20, the default), and the rotational inertia of
each element is multiplied by ``rotary_scale`` (rotary inertia of a 1 mm wire is ~1e-5 of its
bending dynamics).
Time is *not* scaled: the replay runs the path's own 20 s, so nothing about the dynamics needs
matching except damping. The product's rod has no material damping (seed001-tdcr: damping 0);
its implicit scheme damps only what the 100 Hz plan cannot resolve. The replay uses a light
mass-proportional damping (``damping`` 1/s: force -c m v, couple -c J omega; default 2 1/s, a
damping ratio of ~4 % at the 4 Hz first bending mode) and, before the path starts, holds the
first tensions with heavy damping until the rod is at rest, as the product's replay starts from
rest at the first tensions.
"""

from __future__ import annotations

import bisect
import time as _time

import numpy as np


def _import_elastica():
    try:
        import elastica as ea
    except ImportError as exc:  # pragma: no cover - dependency declared in pyproject
        raise RuntimeError("PyElastica is not installed (pip install pyelastica)") from exc
    return ea


_KERNEL = None


def _kernel():
    """The tendon, gravity and damping loads of one step, compiled with numba (PyElastica's own
    dependency); a numpy version costs ~2 ms a step, this one a few microseconds."""
    global _KERNEL
    if _KERNEL is not None:
        return _KERNEL
    import numba

    @numba.njit(cache=True)
    def loads(x, Q, pe, pa, pr, count, tau, mass, vel, omega, J, g, c, F_out, T_out):
        n = Q.shape[2]
        nn = x.shape[1]
        Ce = np.zeros((3, n))                          # world couples per element
        for j in range(pe.shape[0]):
            m = count[j]
            p = np.zeros((3, m))
            for k in range(m):
                e = pe[j, k]
                a = pa[j, k]
                for i in range(3):
                    p[i, k] = (1.0 - a) * x[i, e] + a * x[i, e + 1] + Q[0, i, e] * pr[j, k, 0] \
                        + Q[1, i, e] * pr[j, k, 1] + Q[2, i, e] * pr[j, k, 2]
            for k in range(m - 1):
                d0 = p[0, k + 1] - p[0, k]
                d1 = p[1, k + 1] - p[1, k]
                d2 = p[2, k + 1] - p[2, k]
                ln = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                f0 = tau[j] * d0 / ln
                f1 = tau[j] * d1 / ln
                f2 = tau[j] * d2 / ln
                for side in range(2):           # point k pulled towards k + 1, point k + 1 towards k
                    kk = k if side == 0 else k + 1
                    sg = 1.0 if side == 0 else -1.0
                    e = pe[j, kk]
                    a = pa[j, kk]
                    F_out[0, e] += sg * (1.0 - a) * f0
                    F_out[1, e] += sg * (1.0 - a) * f1
                    F_out[2, e] += sg * (1.0 - a) * f2
                    F_out[0, e + 1] += sg * a * f0
                    F_out[1, e + 1] += sg * a * f1
                    F_out[2, e + 1] += sg * a * f2
                    r0 = p[0, kk] - (1.0 - a) * x[0, e] - a * x[0, e + 1]
                    r1 = p[1, kk] - (1.0 - a) * x[1, e] - a * x[1, e + 1]
                    r2 = p[2, kk] - (1.0 - a) * x[2, e] - a * x[2, e + 1]
                    Ce[0, e] += sg * (r1 * f2 - r2 * f1)
                    Ce[1, e] += sg * (r2 * f0 - r0 * f2)
                    Ce[2, e] += sg * (r0 * f1 - r1 * f0)
        for k in range(nn):
            for i in range(3):
                F_out[i, k] += mass[k] * g[i] - c * mass[k] * vel[i, k]
        for el in range(n):
            for b in range(3):
                T_out[b, el] += Q[b, 0, el] * Ce[0, el] + Q[b, 1, el] * Ce[1, el] + Q[b, 2, el] * Ce[2, el]
                T_out[b, el] -= c * (J[b, 0, el] * omega[0, el] + J[b, 1, el] * omega[1, el]
                                     + J[b, 2, el] * omega[2, el])

    _KERNEL = loads
    return loads


def _clamped_rod(ea, robot, z: np.ndarray, soften: float, rotary_scale: float):
    """The description's backbone as a PyElastica rod on the nodes ``z`` (m along the base z axis),
    element 0 a clamp stub around the base with both its nodes and its directors fixed: PyElastica
    clamps at the middle of element 0, where the bending starts, so a uniform mesh would lose half an
    element of bendable length (6 % of the tip deflection at 16 elements). Axial and shear stiffness
    divided by ``soften``, rotational inertia times ``rotary_scale``; disks as point masses split
    between the two nodes around them (keeps their gravity moment) with rotational inertia
    m R^2/4, m R^2/2 on the nearest element. Returns the (not yet finalised) simulator and the rod."""

    class Sim(ea.BaseSystemCollection, ea.Constraints, ea.Forcing):
        pass

    bb = robot.backbone
    if bb.inner_radius > 0:
        raise NotImplementedError("tube backbones are not built in the PyElastica replay")
    n_elem = z.size - 1
    position = np.zeros((3, n_elem + 1))
    position[2] = z
    sim = Sim()
    rod = ea.CosseratRod.straight_rod(
        n_elem, np.array([0.0, 0.0, z[0]]), np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), z[-1] - z[0],
        bb.outer_radius, bb.density, youngs_modulus=bb.youngs_modulus, shear_modulus=bb.shear_modulus,
        position=position)
    rod.shear_matrix[...] /= soften
    s_nodes = np.clip(z, 0.0, None)
    s_elems = 0.5 * (s_nodes[1:] + s_nodes[:-1])
    for d in robot.disks:
        k = min(int(np.searchsorted(z, d.s) - 1), n_elem - 1)
        a = float(np.clip((d.s - z[k]) / (z[k + 1] - z[k]), 0.0, 1.0))
        rod.mass[k] += (1.0 - a) * d.mass
        rod.mass[k + 1] += a * d.mass
        if d.radius:
            e = min(int(np.argmin(np.abs(s_elems - d.s))), n_elem - 1)
            rod.mass_second_moment_of_inertia[:, :, e] += np.diag([0.25, 0.25, 0.5]) * d.mass * d.radius**2
    rod.mass_second_moment_of_inertia[...] *= rotary_scale
    for e in range(n_elem):
        rod.inv_mass_second_moment_of_inertia[:, :, e] = np.linalg.inv(rod.mass_second_moment_of_inertia[:, :, e])
    sim.append(rod)
    sim.constrain(rod).using(ea.FixedConstraint, constrained_position_idx=(0, 1), constrained_director_idx=(0,))
    return sim, rod


def replay(robot, times, tensions, *, n_elem: int = 20, dt: float = 4e-6, soften: float = 30.0,
           rotary_scale: float = 100.0, damping: float = 2.0, settle: float = 1.0, settle_damping: float = 40.0,
           gravity: bool = True, clamp_stub: float = 0.1, time_scale: float = 1.0,
           routing_per_element: int = 4) -> dict:
    """Tip positions (N, 3) of the rod at ``times`` under the tension series (N, n_tendons),
    linearly interpolated, after a damped settle at the first tensions.

    ``time_scale`` k > 1 plays the series k times faster (``times`` compressed by k) with the
    damping matched: the damping coefficient is divided by k, so the damping force at every point
    of the path is what it is at real time; only the inertia forces grow (by k^2), which
    :func:`extrapolated_replay` removes."""
    ea = _import_elastica()
    k_scale = float(time_scale)
    times = np.asarray(times, dtype=float)
    times = times[0] + (times - times[0]) / k_scale
    damping = damping / k_scale
    tensions = np.asarray(tensions, dtype=float)
    bb = robot.backbone
    L = bb.length

    h = clamp_stub * L / n_elem
    z = np.concatenate([[-0.5 * h], np.linspace(0.5 * h, L, n_elem)])
    sim, rod = _clamped_rod(ea, robot, z, soften, rotary_scale)
    s_nodes = np.clip(z, 0.0, None)
    g = np.asarray(robot.gravity, dtype=float) if gravity else np.zeros(3)

    # routing points: the base node, ``routing_per_element`` points inside every element below the
    # tendon's end (at fractions (i + 1/2) / m), and the end node; a point is (element, fraction a
    # between its nodes, offset in the element's frame); its force goes to the two nodes with
    # weights (1 - a, a) and the couple (p - x(a)) x f to the element, which keeps the moment exact
    pts = []
    for t in robot.tendons:
        end = int(np.argmin(np.abs(s_nodes - t.end)))
        rows = [(0, 0.0)]
        for e in range(end):
            rows += [(e, (i + 0.5) / routing_per_element) for i in range(routing_per_element)]
        rows.append((end - 1, 1.0) if end > 0 else (0, 0.0))
        pts.append(rows)
    width = max(len(r) for r in pts)
    pe = np.zeros((len(pts), width), dtype=np.int64)
    pa = np.zeros((len(pts), width))
    pr = np.zeros((len(pts), width, 3))
    count = np.array([len(r) for r in pts], dtype=np.int64)
    for j, (t, rows) in enumerate(zip(robot.tendons, pts)):
        for k, (e, a) in enumerate(rows):
            sp = max(0.0, (1 - a) * z[e] + a * z[e + 1])
            pe[j, k], pa[j, k] = e, a
            pr[j, k, :2] = t.routing(sp)
    t_start = times[0]
    state = {"c": settle_damping, "t0": t_start - settle}
    knots, last = times.tolist(), times.size - 1

    def tension_at(t):
        # linear interpolation of every tendon at once (np.interp per tendon cost ~20 % of a replay)
        tt = t + state["t0"]
        if tt <= t_start:
            return tensions[0]
        i = min(bisect.bisect_right(knots, tt), last)
        a = min(1.0, (tt - knots[i - 1]) / (knots[i] - knots[i - 1]))
        return tensions[i - 1] + a * (tensions[i] - tensions[i - 1])

    kernel = _kernel()

    class Loads(ea.NoForces):
        def apply_forces(self, system, time=np.float64(0.0)):
            kernel(system.position_collection, system.director_collection, pe, pa, pr, count, tension_at(float(time)),
                   system.mass, system.velocity_collection, system.omega_collection,
                   system.mass_second_moment_of_inertia, g, float(state["c"]), system.external_forces,
                   system.external_torques)

        def apply_torques(self, system, time=np.float64(0.0)):
            pass

    sim.add_forcing_to(rod).using(Loads)
    sim.finalize()
    stepper = ea.PositionVerlet()
    t = 0.0
    wall0 = _time.perf_counter()
    n_settle = int(round(settle / dt))
    for _ in range(n_settle):
        t = stepper.step(sim, t, dt)
    state["c"] = damping
    tips = np.zeros((times.size, 3))
    tips[0] = rod.position_collection[:, -1]
    steps = n_settle
    for i in range(1, times.size):
        k = int(round((times[i] - times[i - 1]) / dt))
        for _ in range(k):
            t = stepper.step(sim, t, dt)
        steps += k
        tips[i] = rod.position_collection[:, -1]
        if not np.all(np.isfinite(tips[i])):
            raise RuntimeError(f"PyElastica replay diverged at t = {times[i]:.3f} s (dt {dt:g} s)")
    wall = _time.perf_counter() - wall0
    return {"tips": tips, "steps": steps, "seconds": wall, "us_per_step": 1e6 * wall / max(steps, 1),
            "settings": {"engine": "PyElastica", "n_elem": n_elem, "dt_s": dt, "axial_shear_softening": soften,
                         "rotary_inertia_scale": rotary_scale, "damping_per_s": damping, "settle_s": settle,
                         "settle_damping_per_s": settle_damping, "time_scale": k_scale,
                         "clamp_stub_m": h, "routing_points_per_element": routing_per_element}}


def extrapolated_replay(robot, times, tensions, time_scale: float = 10.0, **options) -> dict:
    """Replay at time scales k and 2k and extrapolate the tips to real time, assuming the
    time-scaling error is the k^2 inertia term: tips = (4 tips(k) - tips(2k)) / 3. Reports both
    runs and the size of the correction (how far from quasi-static the compressed replays were)."""
    a = replay(robot, times, tensions, time_scale=time_scale, **options)
    b = replay(robot, times, tensions, time_scale=2 * time_scale, **options)
    tips = (4 * a["tips"] - b["tips"]) / 3
    return {"tips": tips, "tips_k": a["tips"], "tips_2k": b["tips"],
            "correction_max_m": float(np.max(np.linalg.norm(tips - a["tips"], axis=1))),
            "steps": a["steps"] + b["steps"], "seconds": a["seconds"] + b["seconds"],
            "us_per_step": (a["seconds"] + b["seconds"]) * 1e6 / max(a["steps"] + b["steps"], 1),
            "settings": {**a["settings"], "time_scale": [time_scale, 2 * time_scale],
                         "extrapolation": "tips = (4 tips(k) - tips(2k)) / 3 (removes the k^2 inertia error)"}}


_RELEASE_KERNELS = None


def _release_kernels():
    """Numba kernels of the tip-release replay: the holding wrenches, gravity and settle damping
    of one step; and one implicit step of the Kelvin-Voigt bending and torsion damping."""
    global _RELEASE_KERNELS
    if _RELEASE_KERNELS is not None:
        return _RELEASE_KERNELS
    import numba

    @numba.njit(cache=True)
    def loads(Q, mass, vel, omega, J, g, c, hold, nodes, forces, couples, elems, F_out, T_out):
        for k in range(mass.size):
            for i in range(3):
                F_out[i, k] += mass[k] * g[i] - c * mass[k] * vel[i, k]
        for e in range(Q.shape[2]):
            for b in range(3):
                T_out[b, e] -= c * (J[b, 0, e] * omega[0, e] + J[b, 1, e] * omega[1, e] + J[b, 2, e] * omega[2, e])
        if hold:
            for p in range(nodes.size):
                for i in range(3):
                    F_out[i, nodes[p]] += forces[p, i]
                for q in range(2):                       # each couple split over the two elements at the node
                    e = elems[p, q]
                    if e < 0:
                        continue
                    w = 1.0 if elems[p, 1 - q] < 0 else 0.5
                    for b in range(3):
                        T_out[b, e] += w * (Q[b, 0, e] * couples[p, 0] + Q[b, 1, e] * couples[p, 1]
                                            + Q[b, 2, e] * couples[p, 2])

    @numba.njit(cache=True)
    def rotate(R, M, out):                        # out = R M R^T (3x3)
        for a in range(3):
            for b in range(3):
                acc = 0.0
                for i in range(3):
                    for k in range(3):
                        acc += R[a, i] * M[i, k] * R[b, k]
                out[a, b] = acc

    @numba.njit(cache=True)
    def inv3(M, out):
        c00 = M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1]
        c01 = M[1, 2] * M[2, 0] - M[1, 0] * M[2, 2]
        c02 = M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]
        det = M[0, 0] * c00 + M[0, 1] * c01 + M[0, 2] * c02
        out[0, 0], out[1, 0], out[2, 0] = c00 / det, c01 / det, c02 / det
        out[0, 1] = (M[0, 2] * M[2, 1] - M[0, 1] * M[2, 2]) / det
        out[1, 1] = (M[0, 0] * M[2, 2] - M[0, 2] * M[2, 0]) / det
        out[2, 1] = (M[0, 1] * M[2, 0] - M[0, 0] * M[2, 1]) / det
        out[0, 2] = (M[0, 1] * M[1, 2] - M[0, 2] * M[1, 1]) / det
        out[1, 2] = (M[0, 2] * M[1, 0] - M[0, 0] * M[1, 2]) / det
        out[2, 2] = (M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]) / det

    @numba.njit(cache=True)
    def kelvin_voigt(Q, omega, J, B, lv, tau, dt):
        # J_e dw_e/dt = C_e - C_{e-1}, C_j = tau R B R^T (w_{j+1} - w_j) / l_j in the world frame
        # (R kappa_t = d(omega_world)/ds exactly); implicit Euler, element 0 clamped, no couple past
        # the tip; a block-tridiagonal (3x3) solve. Stable for the stiff, overdamped high modes that
        # an explicit rate would blow up.
        n = Q.shape[2]
        R = np.empty((3, 3))
        D = np.empty((n, 3, 3))                        # D[j]: voronoi j (elements j, j + 1), world
        diag = np.empty((n, 3, 3))
        rhs = np.zeros((n, 3))
        Jw = np.empty((3, 3))
        for j in range(n - 1):
            for a in range(3):
                for b in range(3):
                    R[a, b] = Q[b, a, j + 1]
            rotate(R, B[:, :, j], D[j])
            for a in range(3):
                for b in range(3):
                    D[j, a, b] *= dt * tau / lv[j]
        for e in range(1, n):
            for a in range(3):
                for b in range(3):
                    R[a, b] = Q[b, a, e]
            rotate(R, J[:, :, e], Jw)
            for a in range(3):
                for b in range(3):
                    diag[e, a, b] = Jw[a, b] + D[e - 1, a, b] + (D[e, a, b] if e < n - 1 else 0.0)
            for a in range(3):
                acc = 0.0
                for b in range(3):
                    acc += Jw[a, b] * (R[b, 0] * omega[0, e] + R[b, 1] * omega[1, e] + R[b, 2] * omega[2, e])
                rhs[e, a] = acc
        # Thomas: row e: -D[e-1] w_{e-1} + diag[e] w_e - D[e] w_{e+1} = rhs[e], w_0 = 0
        inv = np.empty((3, 3))
        cp = np.zeros((n, 3, 3))
        dp = np.zeros((n, 3))
        for e in range(1, n):
            M = diag[e].copy()
            v = rhs[e].copy()
            if e > 1:
                for a in range(3):
                    for b in range(3):
                        acc = 0.0
                        for k in range(3):
                            acc += D[e - 1, a, k] * cp[e - 1, k, b]
                        M[a, b] -= acc
                    acc = 0.0
                    for k in range(3):
                        acc += D[e - 1, a, k] * dp[e - 1, k]
                    v[a] += acc
            inv3(M, inv)
            for a in range(3):
                acc = 0.0
                for k in range(3):
                    acc += inv[a, k] * v[k]
                dp[e, a] = acc
                if e < n - 1:
                    for b in range(3):
                        acc = 0.0
                        for k in range(3):
                            acc += inv[a, k] * D[e, k, b]
                        cp[e, a, b] = acc
        w = np.zeros(3)
        for e in range(n - 1, 0, -1):
            for a in range(3):
                acc = dp[e, a]
                if e < n - 1:
                    for k in range(3):
                        acc += cp[e, a, k] * w[k]
                rhs[e, a] = acc
            for a in range(3):
                w[a] = rhs[e, a]
            for a in range(3):
                omega[a, e] = Q[a, 0, e] * w[0] + Q[a, 1, e] * w[1] + Q[a, 2, e] * w[2]

    _RELEASE_KERNELS = (loads, kelvin_voigt)
    return _RELEASE_KERNELS


def first_mode(robot) -> float:
    """First bending angular frequency (rad/s) of the backbone as a uniform cantilever."""
    bb = robot.backbone
    area = np.pi * (bb.outer_radius**2 - bb.inner_radius**2)
    inertia = np.pi * (bb.outer_radius**4 - bb.inner_radius**4) / 4
    return float((1.8751 / bb.length) ** 2 * np.sqrt(bb.youngs_modulus * inertia / (bb.density * area)))


def release(robot, holding: list[tuple[float, np.ndarray, np.ndarray]], gravity: np.ndarray, damping_s: float,
            times: np.ndarray, *, n_elem: int = 21, dt: float = 2e-5, soften: float = 10.0,
            rotary_scale: float = 1.0, settle: float | None = None, clamp_stub: float = 0.1) -> dict:
    """A rod held by point wrenches ``holding`` [(s, force, couple), base frame] under ``gravity``
    settles (mass-proportional damping at twice the first mode, Kelvin-Voigt on) and is released
    at t = 0; positions of the holding stations at ``times`` (s, from 0).

    Kelvin-Voigt damping with time constant ``damping_s`` (couple = damping_s B d kappa/dt, the
    form of the product's rod and of SoRoSim) acts on bending and torsion, stepped implicitly
    after each explicit step (operator splitting); on the axial and shear strains, which the
    held and released rods barely use, it is left out. Every holding station is a node."""
    ea = _import_elastica()
    L = robot.backbone.length
    stations = sorted(float(s) for s, _, _ in holding)
    n_free = n_elem - 1
    h = clamp_stub * L / n_free
    cuts = [0.5 * h] + [s for s in stations if 0.5 * h < s < L - 1e-12] + [L]
    z = [-0.5 * h, 0.5 * h]
    spans = np.diff(cuts)
    counts = np.maximum(1, np.round(n_free * spans / spans.sum()).astype(int))
    counts[-1] += n_free - counts.sum()
    for a, b, k in zip(cuts[:-1], cuts[1:], counts):
        z += list(np.linspace(a, b, k + 1)[1:])
    z = np.asarray(z)
    sim, rod = _clamped_rod(ea, robot, z, soften, rotary_scale)
    nodes = np.array([int(np.argmin(np.abs(z - s))) for s, _, _ in holding], dtype=np.int64)
    forces = np.array([np.asarray(f, dtype=float) for _, f, _ in holding]).reshape(-1, 3)
    couples = np.array([np.asarray(c, dtype=float) for _, _, c in holding]).reshape(-1, 3)
    elems = np.array([[k - 1, k if k < z.size - 1 else -1] for k in nodes], dtype=np.int64)
    g = np.asarray(gravity, dtype=float)
    loads_kernel, kv_kernel = _release_kernels()
    omega_1 = first_mode(robot)
    settle_c = 2.0 * omega_1
    settle = 16.0 / omega_1 if settle is None else settle   # critical damping leaves (1 + 16) e^-16
    state = {"c": settle_c, "hold": True}

    class Loads(ea.NoForces):
        def apply_forces(self, system, time=np.float64(0.0)):
            loads_kernel(system.director_collection, system.mass, system.velocity_collection, system.omega_collection,
                         system.mass_second_moment_of_inertia, g, float(state["c"]), state["hold"], nodes, forces,
                         couples, elems, system.external_forces, system.external_torques)

        def apply_torques(self, system, time=np.float64(0.0)):
            pass

    sim.add_forcing_to(rod).using(Loads)
    sim.finalize()
    stepper = ea.PositionVerlet()
    J, B, lv = rod.mass_second_moment_of_inertia, rod.bend_matrix, rod.rest_voronoi_lengths

    def step(t):
        t = stepper.step(sim, t, dt)
        if damping_s > 0:
            kv_kernel(rod.director_collection, rod.omega_collection, J, B, lv, damping_s, dt)
        return t

    wall0 = _time.perf_counter()
    t = 0.0
    for _ in range(int(round(settle / dt))):
        t = step(t)
    state["c"], state["hold"] = 0.0, False
    times = np.asarray(times, dtype=float)
    out = np.zeros((times.size, nodes.size, 3))
    clock, steps = 0.0, int(round(settle / dt))
    for i, ti in enumerate(times):
        k = int(round((ti - clock) / dt))
        for _ in range(max(k, 0)):
            t = step(t)
        clock += max(k, 0) * dt
        steps += max(k, 0)
        out[i] = rod.position_collection[:, nodes].T
        if not np.all(np.isfinite(out[i])):
            raise RuntimeError(f"PyElastica release diverged at t = {ti:.3f} s (dt {dt:g} s)")
    wall = _time.perf_counter() - wall0
    return {"positions": out, "stations": [float(z[k]) for k in nodes], "steps": steps, "seconds": wall,
            "us_per_step": 1e6 * wall / max(steps, 1),
            "settings": {"engine": "PyElastica", "n_elem": int(z.size - 1), "dt_s": dt, "axial_shear_softening": soften,
                         "rotary_inertia_scale": rotary_scale, "kelvin_voigt_s": damping_s,
                         "kelvin_voigt_on": "bending and torsion (implicit, split)", "settle_s": settle,
                         "settle_damping_per_s": settle_c, "clamp_stub_m": h}}
