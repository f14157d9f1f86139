"""A kinematic tree of revolute joints in CasADi, built from a pinocchio model: the judge's
side of the 7-DoF arm in bench_constraints.py.

Independent of jilqr's rigid backend (which is built from MuJoCo's compiled model): the tree
here comes from pinocchio's own URDF parser, and the forward dynamics is Featherstone's
articulated-body algorithm (ABA) written out in CasADi SX, in pinocchio's spatial
conventions (motion and force vectors with the linear part first, every quantity in its
joint's local frame). `check` compares it with ``pinocchio.aba`` and ``pinocchio``'s frame
placements at random states before it is used. Revolute joints only (``JointModelR{X,Y,Z}``),
no damping or armature (bench_robots.py zeroes the Panda's damping on both sides).
"""

from __future__ import annotations

import numpy as np

_AXES = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}


def _ca():
    import casadi  # noqa: PLC0415  (optional: the bench extra)

    return casadi


def _skew(ca, v):
    return ca.vertcat(ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]), ca.horzcat(-v[1], v[0], 0))


def _rot(ca, axis: int, q):
    c, s = ca.cos(q), ca.sin(q)
    if axis == 0:
        return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))
    if axis == 1:
        return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


class Tree:
    """The revolute tree of pinocchio model `pm` as CasADi expressions."""

    def __init__(self, pm):
        self.nv = pm.nv
        self.parents = [int(p) for p in pm.parents]
        self.axes = []
        for j in range(1, pm.njoints):
            name = pm.joints[j].shortname()
            if name not in _AXES:
                raise NotImplementedError(f"_casadi_rigid: joint {j} is a {name}; only revolute joints")
            self.axes.append(_AXES[name])
        self.placements = [(np.asarray(pm.jointPlacements[j].rotation), np.asarray(pm.jointPlacements[j].translation))
                           for j in range(1, pm.njoints)]
        self.inertias = [(float(pm.inertias[j].mass), np.asarray(pm.inertias[j].lever),
                          np.asarray(pm.inertias[j].inertia)) for j in range(1, pm.njoints)]
        self.gravity = np.asarray(pm.gravity.linear)
        self.pm = pm

    def _local(self, ca, q):
        """(R, p) of each joint in its parent's frame at q."""
        out = []
        for i in range(self.nv):
            R0, p0 = self.placements[i]
            out.append((ca.mtimes(ca.DM(R0), _rot(ca, self.axes[i], q[i])), ca.DM(p0)))
        return out

    def placements_world(self, q):
        """[(R, p)] of each joint in the world frame at q."""
        ca = _ca()
        world = []
        for i, (R, p) in enumerate(self._local(ca, q)):
            par = self.parents[i + 1] - 1
            if par < 0:
                world.append((R, p))
            else:
                Rp, pp = world[par]
                world.append((ca.mtimes(Rp, R), pp + ca.mtimes(Rp, p)))
        return world

    def frame_position(self, q, name: str):
        """The world position of pinocchio frame `name` at q."""
        ca = _ca()
        f = self.pm.frames[self.pm.getFrameId(name)]
        j = int(f.parentJoint)
        if j == 0:
            return ca.DM(np.asarray(f.placement.translation))
        R, p = self.placements_world(q)[j - 1]
        return p + ca.mtimes(R, ca.DM(np.asarray(f.placement.translation)))

    def aba(self, q, v, tau):
        """qdd = ABA(q, v, tau) (Featherstone; pinocchio's conventions)."""
        ca = _ca()
        n = self.nv
        local = self._local(ca, q)

        def motion_to_child(R, p):  # iXλ for motion vectors (linear, angular), from (R, p) = λMi
            Rt = R.T
            return ca.vertcat(ca.horzcat(Rt, -ca.mtimes(Rt, _skew(ca, p))), ca.horzcat(ca.DM.zeros(3, 3), Rt))

        def cross_motion(vel):  # v x (motion)
            w, lin = vel[3:], vel[:3]
            return ca.vertcat(ca.horzcat(_skew(ca, w), _skew(ca, lin)), ca.horzcat(ca.DM.zeros(3, 3), _skew(ca, w)))

        def spatial_inertia(mass, c, Ic):
            C = _skew(ca, ca.DM(c))
            return ca.vertcat(ca.horzcat(mass * ca.DM.eye(3), -mass * C),
                              ca.horzcat(mass * C, ca.DM(Ic) - mass * ca.mtimes(C, C)))

        X, S, vel, c, IA, pA = [], [], [], [], [], []
        for i in range(n):
            Xi = motion_to_child(*local[i])
            Si = ca.DM.zeros(6, 1)
            Si[3 + self.axes[i]] = 1.0
            par = self.parents[i + 1] - 1
            vJ = Si * v[i]
            vi = vJ if par < 0 else ca.mtimes(Xi, vel[par]) + vJ
            I = spatial_inertia(*self.inertias[i])
            X.append(Xi)
            S.append(Si)
            vel.append(vi)
            c.append(ca.mtimes(cross_motion(vi), vJ))
            IA.append(I)
            pA.append(-ca.mtimes(cross_motion(vi).T, ca.mtimes(I, vi)))  # v x* (I v)
        U, D, u = [None] * n, [None] * n, [None] * n
        for i in reversed(range(n)):
            U[i] = ca.mtimes(IA[i], S[i])
            D[i] = ca.mtimes(S[i].T, U[i])
            u[i] = tau[i] - ca.mtimes(S[i].T, pA[i])
            par = self.parents[i + 1] - 1
            if par >= 0:
                Ia = IA[i] - ca.mtimes(U[i], U[i].T) / D[i]
                pa = pA[i] + ca.mtimes(Ia, c[i]) + U[i] * u[i] / D[i]
                IA[par] = IA[par] + ca.mtimes(X[i].T, ca.mtimes(Ia, X[i]))
                pA[par] = pA[par] + ca.mtimes(X[i].T, pa)
        a0 = ca.vertcat(ca.DM(-self.gravity), ca.DM.zeros(3, 1))
        acc, qdd = [None] * n, [None] * n
        for i in range(n):
            par = self.parents[i + 1] - 1
            ap = ca.mtimes(X[i], a0 if par < 0 else acc[par]) + c[i]
            qdd[i] = (u[i] - ca.mtimes(U[i].T, ap)) / D[i]
            acc[i] = ap + S[i] * qdd[i]
        return ca.vertcat(*qdd)

    def functions(self, dt: float, frames=()):
        """``(step, {frame: position})`` as casadi Functions of x = (q, v) (and u): the
        semi-implicit Euler step of MuJoCo (v+ = v + dt qdd, q+ = q + dt v+)."""
        ca = _ca()
        n = self.nv
        x = ca.SX.sym("x", 2 * n)
        u = ca.SX.sym("u", n)
        q, v = x[:n], x[n:]
        v1 = v + dt * self.aba(q, v, u)
        step = ca.Function("step", [x, u], [ca.vertcat(q + dt * v1, v1)])
        pos = {name: ca.Function(f"p_{name}", [x], [self.frame_position(q, name)]) for name in frames}
        return step, pos

    def check(self, frames=(), trials: int = 5, seed: int = 0) -> float:
        """The largest difference to pinocchio's ABA and frame placements at random states
        (raises AssertionError above 1e-9)."""
        import pinocchio as pin  # noqa: PLC0415

        ca = _ca()
        n = self.nv
        qs, vs, ts = ca.SX.sym("q", n), ca.SX.sym("v", n), ca.SX.sym("t", n)
        aba = ca.Function("aba", [qs, vs, ts], [self.aba(qs, vs, ts)])
        pos = {name: ca.Function("p", [qs], [self.frame_position(qs, name)]) for name in frames}
        data = self.pm.createData()
        rng = np.random.default_rng(seed)
        worst = 0.0
        for _ in range(trials):
            q, v, t = rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), rng.uniform(-20, 20, n)
            ref = pin.aba(self.pm, data, q, v, t)
            worst = max(worst, float(np.max(np.abs(np.asarray(aba(q, v, t)).ravel() - ref))))
            pin.framesForwardKinematics(self.pm, data, q)
            for name, fn in pos.items():
                p_ref = data.oMf[self.pm.getFrameId(name)].translation
                worst = max(worst, float(np.max(np.abs(np.asarray(fn(q)).ravel() - p_ref))))
        assert worst < 1e-9, f"_casadi_rigid: {worst:.2e} from pinocchio"
        return worst
