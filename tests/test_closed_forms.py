"""Closed-form IK per limb (``pkmerror.core.kernels.closed``), found from the joints:

- which built-in limbs get one, and of which kind (ball and line, slide, swing and hinge,
  with their orientation turns), and that a chain off its geometric conditions gets none;
- each helper on its own: every branch of the slide, swing and hinge and of the ball and
  line, from a start near it, rebuilds the point (an independent forward model written
  here), the fdlibm arctangent within an ulp of libm's;
- the kernel's IK with the closed forms equals the reference continuation on every joint
  (test_generated_general checks every built-in), and a pose no chain reaches is reported
  as failed, not solved.

Units mm, rad.
"""
from __future__ import annotations

import numpy as np

import pkmerror as pe
from pkmerror.core import kernels
from pkmerror.core import kinematics as kin
from pkmerror.core.kernels import closed, general
from fakes import uniform

H = closed.helpers()


def _rot(a, th):
    a = np.asarray(a, float) / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def _perpendicular_pair(rng):
    """Random unit a and unit b perpendicular to it."""
    a = rng.normal(size=3)
    a /= np.linalg.norm(a)
    b = np.cross(a, rng.normal(size=3))
    return a, b / np.linalg.norm(b)


def _plans(name):
    m = pe.load_model(name)
    cm = kernels.compile_model(m)
    ik, _ = general.groups(cm, m)
    return m, cm, [closed.plan(cm, g, cm.L) for g in ik]


def test_the_limbs_closed_forms_are_found_from_their_joints():
    m, cm, plans = _plans("pkmt5")
    # limb 1, U-R-P-R onto the hinge: the ball (the U) and line (the strut), then the
    # strut's spin and the hinge from the hinge frame's rotation
    assert [s.kind for s in plans[0]] == ["ball_line"]
    assert [int(cm.e_joint[t[0]]) for t in plans[0][0].turns] == [2, 4]
    # the two-link limbs: slider a, swing and link 2 onto the S centre, then slider b,
    # swing and link 3 onto D, the R at D from the loop's rotation
    for p, base in ((plans[1], 5), (plans[2], 15)):
        assert [s.kind for s in p] == ["slide_swing_hinge"] * 2
        assert [int(cm.e_joint[e]) for e in p[0].pos] == [base, base + 1, base + 2]
        assert [len(s.turns) for s in p] == [0, 1]
    _, _, hexa = _plans("hexapod")
    assert len(hexa) == 6 and all([s.kind for s in p] == ["ball_line"] for p in hexa)
    # planar limbs of revolute joints only: no closed form here (Gauss-Newton)
    _, _, five = _plans("fivebar")
    assert all(p is None for p in five)


def test_a_chain_off_its_conditions_gets_no_closed_form():
    """The hinge axis tilted out of perpendicular to the slide: not a slide, swing and
    hinge; the U's two axes not meeting: not a ball."""
    size = 1000.0
    a, b = np.array([1.0, 0, 0]), np.array([0, 0, 1.0])
    info = [(0, 2, np.zeros(3), a), (1, 1, np.zeros(3), a), (2, 1, np.zeros(3), b)]
    p0 = np.array([800.0, 0, 0])
    assert closed._slide_swing_hinge(info, p0, size) is not None
    tilted = info[:2] + [(2, 1, np.zeros(3), _rot([0, 1, 0], 0.01) @ b)]
    assert closed._slide_swing_hinge(tilted, p0, size) is None
    ball = [(0, 1, np.zeros(3), np.array([0, 1.0, 0])), (1, 1, np.zeros(3), b),
            (2, 2, np.zeros(3), a)]
    assert closed._ball_line(ball, p0, size) is not None
    offset = [ball[0], (1, 1, np.array([0, 0, 5.0]), b), ball[2]]
    assert closed._ball_line(offset, p0, size) is None


def _ssh_point(q, t1, t2, a, b, r):
    """Slide q along a, swing t1 about a, hinge t2 about b: the point (independent model)."""
    return q * a + _rot(a, t1) @ (_rot(b, t2) @ r)


def _hinge_angle(b, r, v):
    """The turn about b taking r onto v (both normal to b, of one length)."""
    return np.arctan2(b @ np.cross(r, v), r @ v)


def test_every_branch_of_the_slide_swing_and_hinge():
    """A point has four: the link's height along the slide either side of the hinge
    centre (the slide moved by twice it), the swing either side of the line (half a turn
    apart, the hinge mirrored). From a start near each, that one."""
    rng = np.random.default_rng(5)
    for _ in range(30):
        a, b = _perpendicular_pair(rng)
        r = np.cross(b, rng.normal(size=3))
        r *= 300.0 / np.linalg.norm(r)          # the link, in the plane normal to b
        n = np.cross(b, a)
        q, t1, t2 = rng.uniform(-500, 500), rng.uniform(-3, 3), rng.uniform(-3, 3)
        d = _ssh_point(q, t1, t2, a, b, r)
        al, be = a @ _rot(b, t2) @ r, n @ _rot(b, t2) @ r
        k = (b @ np.cross(r, a), b @ np.cross(r, n), r @ a, r @ n, r @ r)
        for sa in (1, -1):
            for sb in (1, -1):
                branch = (q + al - sa * al, t1 + (0.0 if sb == 1 else np.pi),
                          _hinge_angle(b, r, sa * al * a + sb * be * n))
                np.testing.assert_allclose(_ssh_point(*branch, a, b, r), d, atol=1e-9)
                sol = H["slide_swing_hinge"](*d, *a, *b, *n, *k, branch[0] + 0.01,
                                             branch[1] + 0.05, branch[2] + 0.05)
                assert sol[7]
                np.testing.assert_allclose(_ssh_point(*sol[:3], a, b, r), d, atol=1e-9)
                # the cosines and sines it gives for the frames: the angles'
                np.testing.assert_allclose(sol[3:7], [np.cos(sol[1]), np.sin(sol[1]),
                                                      np.cos(sol[2]), np.sin(sol[2])],
                                           rtol=0, atol=1e-12)
                if abs(al) > 1.0 and abs(be) > 1.0:     # four distinct branches
                    assert abs(sol[0] - branch[0]) < 1e-9
                    assert abs(np.sin((sol[1] - branch[1]) / 2)) < 1e-12
                    assert abs(np.sin((sol[2] - branch[2]) / 2)) < 1e-12
        # out of the link's reach: reported, the start returned
        far = d + 1e4 * n
        assert H["slide_swing_hinge"](*far, *a, *b, *n, *k, 1.0, 2.0, 3.0)[:3] == (1.0, 2.0, 3.0)
        assert not H["slide_swing_hinge"](*far, *a, *b, *n, *k, 1.0, 2.0, 3.0)[7]


def test_every_branch_of_the_ball_and_line():
    rng = np.random.default_rng(6)
    for _ in range(20):
        a, b = _perpendicular_pair(rng)
        w = rng.normal(size=3)
        w /= np.linalg.norm(w)
        k = rng.uniform(-50, 50)
        t1, t2, q = rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(200, 900)
        v = (q + k) * (_rot(a, t1) @ _rot(b, t2) @ w)
        for start in ((t1, t2, q), (t1 + np.pi, -t2, -q - 2 * k)):
            sol = H["ball_line"](*v, k, *a, *b, *w, start[0] + 0.05, start[1] + 0.05,
                                 start[2] + 1.0)
            assert sol[3]
            rebuilt = (sol[2] + k) * (_rot(a, sol[0]) @ _rot(b, sol[1]) @ w)
            np.testing.assert_allclose(rebuilt, v, atol=1e-9)
            assert np.sign(sol[2] + k) == np.sign(start[2] + k)


def test_the_arctangent_within_an_ulp_of_libm():
    from numba import njit
    at = njit(H["_atan2"])
    rng = np.random.default_rng(0)
    n = 100_000
    y = rng.normal(size=n) * 10.0 ** rng.uniform(-25, 25, n)
    x = rng.normal(size=n) * 10.0 ** rng.uniform(-25, 25, n)
    y[:5000], x[:5000] = rng.normal(size=5000), rng.normal(size=5000)
    got = np.array([at(a, b) for a, b in zip(y, x)])
    ref = np.arctan2(y, x)
    assert np.max(np.abs(got - ref) / np.spacing(np.abs(ref))) <= 1.0
    for yy, xx in ((0.0, 1.0), (0.0, -1.0), (-0.0, -1.0), (1.0, 0.0), (-1.0, 0.0),
                   (np.inf, 1.0), (1.0, -np.inf), (1e-30, -1.0)):
        assert at(yy, xx) == np.arctan2(yy, xx)
    assert np.isnan(at(np.nan, 1.0))


def test_the_closed_form_ik_equals_the_continuation_and_reports_what_it_cannot_reach():
    m = pe.load_model("pkmt5")
    X = uniform(m, 200, seed=44)
    U, res, fail = kernels.ik(m, X, grid=kin.warm_start(m))
    ref = kin.solve_ik(m, X, route="reference")
    assert np.all(fail == -1) and np.all(res < 1e-10)
    np.testing.assert_allclose(U[:, :m.n_joints], ref.q, rtol=0, atol=1e-7)
    # the EE 3 m above the workspace: no limb closes on it (the two-link limbs' links are
    # too short: out of reach, nothing written; limb 1's strut reaches, but its hinge frame
    # cannot turn onto the EE's, whose spin belongs to the pose it came from)
    gen = kernels.general_kernel(m)
    T = kin.solve(m, X[:1]).T_ee[0].copy()
    T[2, 3] += 3000.0
    q = U[0, :m.n_joints].copy()
    for li in range(3):
        start = q.copy()
        r = getattr(gen.module, f"closed_L{li}")(q, T[:3, :3].copy(), T[:3, 3].copy(), gen.G)
        assert not r < 1e-10
        if li > 0:                      # out of reach: inf, nothing written
            assert np.isinf(r)
            np.testing.assert_array_equal(q, start)
        q = start
    # and the kernel reports the pose failed
    Tb = np.broadcast_to(T, (1, 1, 4, 4)).copy()
    _, res, fail = kernels._run(m, 0, X[:1], Tb, U[:1].copy(), grid=kin.warm_start(m),
                                predict=True, maxit=20)
    assert fail[0] != -1 and not res[0] < 1e-10
