"""The C99 port of ``kkt-riccati``'s active-set method (``mhe_drive/export/c/riccati_active_set.c``)
against the numba kernel ``active_set_staged``, window by window, on MHE windows captured
from a run of the ``mhe`` estimator (the default bounds and tightened ones that hold rows
of every kind: x, w, residual and flux half-plane rows)."""

from __future__ import annotations

import ctypes
import functools
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from mhe_drive.drive.profiles import get_profile
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.estimators.mhe import make_estimator
from mhe_drive.logs import RecordedLog, measurements
from mhe_drive.simulate import simulate
from solvers.kkt import _riccati_kernels as K
from solvers.kkt.riccati import ACTIVE_SET_PASSES

CC = shutil.which("cc") or shutil.which("gcc")
pytestmark = pytest.mark.skipif(CC is None, reason="no C compiler (cc or gcc) on PATH")

FRAGMENT = Path(__file__).resolve().parents[2] / "mhe_drive" / "export" / "c" / "riccati_active_set.c"
CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wvla", "-fPIC", "-shared"]
DRIVE = drive_parameters("andersson2018")
I_C = DRIVE.motor.psi_f / DRIVE.motor.L_q
EPS = 1e-7  # the mhe estimator's default eps_abs = eps_rel

#: test-only prelude (the export's generated prelude defines the same names) and an entry
#: point that copies one window in, solves it and copies the answer out
HARNESS = r"""
#include <math.h>
typedef REAL real;
#define R(x) ((real)(x))
#define R_SQRT(x) ((real)sqrt(x))
#define R_FABS(x) ((real)fabs(x))
#include "riccati_active_set.h"
#include "riccati_active_set.c"
#if KR_IPM
#include "riccati_ipm.c"
#endif

static kr_qp qp;

static void copy_in(real *dst, const double *src, int n) { int i; for (i = 0; i < n; ++i) dst[i] = src[i]; }
static void copy_out(double *dst, const real *src, int n) { int i; for (i = 0; i < n; ++i) dst[i] = src[i]; }

int kr_test_solve(const double *A, const double *B, const double *c, const double *Q, const double *q,
                  const double *Rw, const double *r, const double *C, const double *lb, const double *ub,
                  double eps_abs, double eps_rel, int max_iter, signed char *act,
                  double *x, double *w, double *lam, double *y, int *counts)
{
    int code, j;
    copy_in(&qp.A[0][0][0], A, KR_N * KR_NX * KR_NX);
#if !KR_B_IDENTITY
    copy_in(&qp.B[0][0][0], B, KR_N * KR_NX * KR_NW);
#else
    (void)B;
#endif
    copy_in(&qp.c[0][0], c, KR_N * KR_NX);
    copy_in(&qp.Q[0][0][0], Q, KR_N1 * KR_NX * KR_NX);
    copy_in(&qp.q[0][0], q, KR_N1 * KR_NX);
    copy_in(&qp.Rw[0][0][0], Rw, KR_N * KR_NW * KR_NW);
    copy_in(&qp.r[0][0], r, KR_N * KR_NW);
    copy_in(&qp.C[0][0][0], C, KR_N1 * KR_NC * KR_NX);
    copy_in(qp.lb, lb, KR_MR);
    copy_in(qp.ub, ub, KR_MR);
    for (j = 0; j < KR_MR; ++j) qp.act[j] = act[j];
    code = kr_active_set(&qp, eps_abs, eps_rel, max_iter, &counts[0]);
    counts[1] = qp.ncol;
    for (j = 0; j < KR_MR; ++j) act[j] = qp.act[j];
    copy_out(x, &qp.x[0][0], KR_N1 * KR_NX);
    copy_out(w, &qp.w[0][0], KR_N * KR_NW);
#if KR_DUALS
    copy_out(lam, &qp.lam[0][0], KR_N * KR_NX);
    copy_out(y, qp.y, KR_MR);
#else
    (void)lam;
    (void)y;
#endif
    return code;
}

#if KR_IPM
/* the interior point alone on a window, from the iterate (x, w, lam, zx, zw) given: its status,
   the iterate on return */
int kr_test_ipm(const double *A, const double *B, const double *c, const double *Q, const double *q,
                const double *Rw, const double *r, const double *C, const double *lb, const double *ub,
                double eps, int max_iter, int warm, double margin, double *x, double *w, double *lam,
                double *zx, double *zw, int *iterations)
{
    int code;
    signed char act[KR_MR] = {0};
    double sx[KR_N1 * KR_NX], sw[KR_N * KR_NW], sl[KR_N * KR_NX], y[KR_MR];
    int counts[2];
    /* the window loaded (by a zero-pass active-set call that solves nothing), then the iterate */
    kr_test_solve(A, B, c, Q, q, Rw, r, C, lb, ub, eps, eps, 0, act, sx, sw, sl, y, counts);
    copy_in(&qp.x[0][0], x, KR_N1 * KR_NX);
    copy_in(&qp.w[0][0], w, KR_N * KR_NW);
    copy_in(&qp.lam[0][0], lam, KR_N * KR_NX);
    copy_in(&qp.zx[0][0], zx, KR_N1 * KR_MXW);
    copy_in(&qp.zw[0][0], zw, KR_N * KR_MWW);
    code = kr_ipm(&qp, eps, eps, max_iter, warm, margin, iterations);
    copy_out(x, &qp.x[0][0], KR_N1 * KR_NX);
    copy_out(w, &qp.w[0][0], KR_N * KR_NW);
    copy_out(lam, &qp.lam[0][0], KR_N * KR_NX);
    copy_out(zx, &qp.zx[0][0], KR_N1 * KR_MXW);
    copy_out(zw, &qp.zw[0][0], KR_N * KR_MWW);
    return code;
}

int kr_test_unused(void) { int it; return kr_ipm_solve(&qp, 1e-7, 1e-7, 1, 0, 1e-3, &it); }
#endif
"""


def build(
    tmp: Path, N: int, nx: int, nw: int, nc: int, cap: int, duals: int = 1, identity: int = 0, ipm: int = 0
) -> ctypes.CDLL:
    """Compile the harness with the fragment for these sizes, with or without the
    multipliers, for general ``B_k`` or (``identity``) ``B_k = I``, and load it."""
    src = tmp / "harness.c"
    src.write_text(HARNESS)
    lib = tmp / f"kr_{N}_{nx}_{nw}_{nc}_{cap}_{duals}_{identity}_{ipm}.so"
    sizes = [f"-DKR_N={N}", f"-DKR_NX={nx}", f"-DKR_NW={nw}", f"-DKR_NC={nc}", f"-DKR_CAP={cap}"]
    sizes += [f"-DKR_DUALS={duals}", f"-DKR_B_IDENTITY={identity}", f"-DKR_IPM={ipm}", "-DREAL=double"]
    cmd = [str(CC), *CFLAGS, *sizes, f"-I{FRAGMENT.parent}", str(src), "-o", str(lib), "-lm"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return ctypes.CDLL(str(lib))


def row_bounds(v: dict[str, np.ndarray], nx: int, nw: int, nc: int) -> tuple[np.ndarray, np.ndarray]:
    """The bound rows' ``(lb, ub)`` in canonical order (x, w, C rows), from the buffer's
    ``h, mask`` form (``inf`` where the mask is 0), as ``active_set_staged`` forms them."""
    hx, mx, hw, mw = v["hx"], v["mx"], v["hw"], v["mw"]

    def pair(h: np.ndarray, m: np.ndarray, col: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        ub = np.where(m[:, col : col + n] != 0, h[:, col : col + n], np.inf)
        lb = np.where(m[:, col + n : col + 2 * n] != 0, -h[:, col + n : col + 2 * n], -np.inf)
        return lb.reshape(-1), ub.reshape(-1)

    groups = [pair(hx, mx, 0, nx), pair(hw, mw, 0, nw), pair(hx, mx, 2 * nx, nc)]
    return np.concatenate([g[0] for g in groups]), np.concatenate([g[1] for g in groups])


Windows = list[tuple[np.ndarray, np.ndarray]]


@functools.cache
def torque_step_log(duration: float = 0.2) -> tuple[RecordedLog, float, float]:
    """A torque-step run with sensor feedback as a recorded log, and its initial angle and speed."""
    run = simulate(DRIVE, get_profile("andersson2018-torque-step"), duration=duration, seed=3)
    log = RecordedLog(t=run.t, Ts=DRIVE.Ts, v_ab=run.v_ab, i_abc=run.i_abc_meas)
    return log, float(run.theta[0]), float(run.omega[0])


def capture(options: dict) -> tuple[tuple[int, ...], Windows]:
    """The solver buffer and the warm-start active set of every active-set solve of the
    ``mhe`` estimator (N = 5) on the torque-step log, and the window dimensions."""
    log, theta0, omega0 = torque_step_log()
    est = make_estimator(DRIVE.motor, DRIVE.Ts, N=5, **options)
    est.reset(theta0, omega0)
    windows: list[tuple[np.ndarray, np.ndarray]] = []
    kernel = K.active_set_staged

    def recording(buf, off, N, nx, nw, nc, *rest):  # type: ignore[no-untyped-def]
        windows.append((buf.copy(), rest[4].copy()))
        return kernel(buf, off, N, nx, nw, nc, *rest)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(K, "active_set_staged", recording)
        for m in measurements(log):
            est.step(m)
    # the first call is the setup's compile run on a copy of the buffers
    return est.solver._dims, windows[1:]


CASES = {
    "default": {},
    "w rows": {"w_sigmas": 0.7},
    "residual rows": {"w_sigmas": 1.0, "v_max": 0.008 * I_C},
    "half-plane rows": {"w_sigmas": 1.0, "psi_min": 0.99 * I_C},
    "x rows, fallbacks": {"w_sigmas": 1.0, "i_max": 60.0},
}


#: the cases of the default run (the others: -m slow)
FAST = ("default", "w rows", "x rows, fallbacks")


@pytest.fixture(
    scope="module",
    params=[c if c in FAST else pytest.param(c, marks=pytest.mark.slow) for c in CASES],
)
def captured(request):  # type: ignore[no-untyped-def]
    return request.param, *capture(CASES[request.param])


Solved = tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def solve_c(
    lib: ctypes.CDLL, dims: tuple[int, ...], buf: np.ndarray, act0: np.ndarray, eps: float = EPS
) -> Solved:
    """``(code, act, x, w, lam, y)`` of the C method (code 1: solved) on the window in ``buf``
    (the solver's buffer layout) warm started from ``act0``."""
    N, nx, nw, nc = dims
    mr = act0.size
    v = K.views(buf, N, nx, nw, nc)
    lb, ub = row_bounds(v, nx, nw, nc)
    act = act0.astype(np.int8)
    x, w, lam, y = np.zeros((N + 1, nx)), np.zeros((N, nw)), np.zeros((N, nx)), np.zeros(mr)
    counts = np.zeros(2, dtype=np.intc)
    arrays = [np.ascontiguousarray(v[f]) for f in ("A", "B", "c", "Q", "q", "R", "r", "C")]
    code = lib.kr_test_solve(
        *[a.ctypes.data_as(ctypes.c_void_p) for a in (*arrays, lb, ub)],
        ctypes.c_double(eps), ctypes.c_double(eps), ctypes.c_int(ACTIVE_SET_PASSES),
        *[a.ctypes.data_as(ctypes.c_void_p) for a in (act, x, w, lam, y, counts)],
    )  # fmt: skip
    return int(code == 1), act.astype(np.int64), x, w, lam, y


def solve_numba(dims: tuple[int, ...], buf: np.ndarray, act0: np.ndarray, cap: int) -> Solved:
    """The same with the numba kernel ``active_set_staged`` (code 1: solved)."""
    N, nx, nw, nc = dims
    _, off = K.layout(N, nx, nw, nc)
    buf = buf.copy()
    act = act0.copy()
    y = np.zeros(act.size)
    iw, fw = K.active_set_work(N, nx, nw, nc, cap)
    code, _ = K.active_set_staged(buf, off, N, nx, nw, nc, EPS, EPS, ACTIVE_SET_PASSES, cap, act, y, iw, fw)
    v = K.views(buf, N, nx, nw, nc)
    return int(code == K.SOLVED), act, v["x"], v["w"], v["lam"], y


def test_c_active_set_equals_the_numba_kernel(captured, tmp_path: Path) -> None:
    """Every captured window: same outcome (solved or handed to the interior point), same
    active set, and in double the same primal, dynamics and bound multipliers to 1e-12
    (relative to the window's scale); without the multipliers (``KR_DUALS 0``) and with
    ``B_k = I`` written in (``KR_B_IDENTITY 1``) the same primal solution and active set."""
    name, dims, windows = captured
    N, nx, nw, nc = dims
    mr = (N + 1) * nx + N * nw + (N + 1) * nc
    cap = min(128, mr)  # the solver's default max_active, as the estimator runs it
    lib = build(tmp_path, N, nx, nw, nc, cap)
    lib_primal = build(tmp_path, N, nx, nw, nc, cap, duals=0, identity=1)  # the window's B_k = I
    held = fallbacks = 0
    for buf, act0 in windows:
        code, ref_act, ref_x, ref_w, ref_lam, ref_y = solve_numba(dims, buf, act0, cap)
        c_code, act, x, w, lam, y = solve_c(lib, dims, buf, act0)
        p_code, p_act, p_x, p_w, _, _ = solve_c(lib_primal, dims, buf, act0)
        assert c_code == code == p_code, name
        if not code:
            fallbacks += 1
            continue
        np.testing.assert_array_equal(act, ref_act)
        np.testing.assert_array_equal(p_act, ref_act)
        held += int(np.count_nonzero(act) > 0)
        scale = 1.0 + np.abs(ref_x).max()
        for got in (x, p_x):
            assert np.abs(got - ref_x).max() <= 1e-12 * scale, name
        for got in (w, p_w):
            assert np.abs(got - ref_w).max() <= 1e-12 * scale, name
        m_scale = 1.0 + max(np.abs(ref_lam).max(), np.abs(ref_y).max())
        assert np.abs(lam - ref_lam).max() <= 1e-12 * m_scale, name
        assert np.abs(y - ref_y).max() <= 1e-12 * m_scale, name
    assert len(windows) > 1500
    if name != "default":  # the tightened bounds do hold rows
        assert held > 10, name
    if name == "x rows, fallbacks":
        assert fallbacks > 0


def test_c_fragment_has_no_dynamic_memory_or_recursion() -> None:
    """No allocation, no library call beyond the math macros; every function is defined
    before its first call (``static``, in order), so none calls itself or a later one."""
    text = FRAGMENT.read_text()
    for word in ("malloc", "calloc", "realloc", "free(", "alloca", "#include"):
        assert word not in text, word
    names = re.findall(r"^static \w+ \**(kr_\w+)\(", text, flags=re.M)
    assert "kr_active_set" in names
    for i, fn in enumerate(names):
        body = text.split(f" {fn}(", 1)[1].split("\n}\n", 1)[0]
        for later in names[i:]:
            assert f"{later}(" not in body, (fn, later)


def test_c_interior_point_equals_the_numba_kernel(tmp_path: Path) -> None:
    """Every window the estimator hands to the interior point (the active set cannot settle:
    the tightened case with fallbacks), from the same iterate: same status and iterations,
    and the same answer to 1e-12 (``riccati_ipm.c`` against ``ipm_staged``)."""
    log, theta0, omega0 = torque_step_log()
    est = make_estimator(DRIVE.motor, DRIVE.Ts, N=5, **CASES["x rows, fallbacks"])
    est.reset(theta0, omega0)
    calls: list[tuple[np.ndarray, bool, np.ndarray, tuple[int, int]]] = []
    kernel = K.ipm_staged

    def recording(buf, off, N, nx, nw, nc, eps_abs, eps_rel, max_iter, warm, margin):  # type: ignore[no-untyped-def]
        before = buf.copy()
        result = kernel(buf, off, N, nx, nw, nc, eps_abs, eps_rel, max_iter, warm, margin)
        calls.append((before, bool(warm), buf.copy(), result))
        return result

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(K, "active_set_staged", K.active_set_staged)
        mp.setattr(K, "ipm_staged", recording)
        for m in measurements(log):
            est.step(m)
    dims = est.solver._dims
    N, nx, nw, nc = dims
    lib = build(tmp_path, N, nx, nw, nc, min(128, (N + 1) * nx + N * nw + (N + 1) * nc), ipm=1)
    eps, max_iter, margin = 1e-7, 100, 1e-3  # the estimator's default settings
    calls = calls[1:]  # the first is the setup's compile run on a copy
    assert len(calls) > 50
    for before, warm, after, (code, iters) in calls:
        v, ref = K.views(before, *dims), K.views(after, *dims)
        lb, ub = row_bounds(v, nx, nw, nc)
        arrays = [np.ascontiguousarray(v[f]) for f in ("A", "B", "c", "Q", "q", "R", "r", "C")]
        it = [np.ascontiguousarray(v[f]).copy() for f in ("x", "w", "lam", "zx", "zw")]
        count = np.zeros(1, dtype=np.intc)
        c_code = lib.kr_test_ipm(
            *[a.ctypes.data_as(ctypes.c_void_p) for a in (*arrays, lb, ub)],
            ctypes.c_double(eps), ctypes.c_int(max_iter), ctypes.c_int(int(warm)), ctypes.c_double(margin),
            *[a.ctypes.data_as(ctypes.c_void_p) for a in (*it, count)],
        )  # fmt: skip
        assert (c_code, int(count[0])) == (code, iters)
        scale = 1.0 + np.abs(ref["x"]).max()
        assert np.abs(it[0] - ref["x"]).max() <= 1e-12 * scale
        assert np.abs(it[1] - ref["w"]).max() <= 1e-12 * scale
