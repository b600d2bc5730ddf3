"""Generated C for the NMPC's real-time iteration, compiled once and cached on disk.

CasADi's :class:`casadi.CodeGenerator` writes the stage and terminal linearisations of
:mod:`uavdrop.control.nmpc_problem` as C; a small C driver (:data:`DRIVER_SOURCE`) loops over the
stages, fills HPIPM's OCP QP in place and solves it, so one real-time iteration is one call from
Python (ctypes) with preallocated arrays. The generated code does not depend on the number of
stages, so N = 20 and N = 40 share one library.

The shared library lives in the cache directory (``$UAVDROP_CACHE``, else ``~/.cache/uavdrop``,
else a per-user temporary folder when home is read-only) under a name keyed by a hash of the
generated sources, the compiler command and the CasADi version: a change of model, weights or
CasADi builds a new one, anything else reuses it. HPIPM and BLASFEO come with the casadi wheel
(headers in ``casadi/include``). :func:`compiler_available` says whether this path can be taken.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from uavdrop.control.nmpc_problem import (
    BOUNDED_INPUTS,
    NP,
    OcpSpec,
    stage_linearisation,
    terminal_linearisation,
)
from uavdrop.model.dynamics import NX

CFLAGS = ("-O2", "-shared", "-fPIC", "-std=c99")
MODEL_BASENAME = "uavdrop_nmpc_model"

DRIVER_SOURCE = r"""
/* One Gauss-Newton real-time iteration: linearise every stage, fill HPIPM's OCP QP, solve.
   Two QPs share the data: without the input bounds (one Riccati pass) and with them (the
   interior point iterations). When the unbounded solution satisfies the bounds it solves the
   bounded QP too (every multiplier zero), and the interior point method is skipped. After a
   step with an active bound the next one goes straight to the bounded QP (bounds tend to stay
   active for a while), until a bounded solution leaves every bound inactive again. */
#include <stdlib.h>
#include <string.h>

#include "hpipm_d_ocp_qp.h"
#include "hpipm_d_ocp_qp_dim.h"
#include "hpipm_d_ocp_qp_ipm.h"
#include "hpipm_d_ocp_qp_sol.h"
#include "uavdrop_nmpc_model.h"

#define NX @NX@
#define NU 4
#define NP @NP@
#define NB @NB@
#define BOUND_TOL 1e-6
static int IDXBU[NB] = {@IDXBU@};

typedef struct {
    struct d_ocp_qp_dim dim;
    struct d_ocp_qp qp;
    struct d_ocp_qp_sol sol;
    struct d_ocp_qp_ipm_arg arg;
    struct d_ocp_qp_ipm_ws ws;
    void *mem[5];
} qp_t;

typedef struct {
    int n;
    int last_active; /* the previous step had an active bound */
    qp_t qp[2]; /* 0: without input bounds, 1: with them */
    double A[NX * NX], B[NX * NU], xn[NX], Q[NX * NX], S[NU * NX], R[NU * NU];
    double q[NX], r[NU], c, b[NX];
    double *lb, *ub; /* N x NB */
    const casadi_real *argp[16];
    casadi_real *resp[16];
    casadi_int *iw;
    casadi_real *w;
} rti_t;

static void qp_free(qp_t *q) {
    int i;
    for (i = 0; i < 5; i++) free(q->mem[i]);
}

static int qp_init(qp_t *q, int n, int nb, int mode, int iter_max, double tol, int ric_alg,
                   int pred_corr) {
    int *dims = (int *)calloc(6 * (n + 1), sizeof(int));
    int *nx = dims, *nu = dims + (n + 1), *nbx = dims + 2 * (n + 1), *nbu = dims + 3 * (n + 1);
    int *ng = dims + 4 * (n + 1), *ns = dims + 5 * (n + 1);
    int k;
    if (!dims) return 1;
    for (k = 0; k <= n; k++) {
        nx[k] = k == 0 ? 0 : NX; /* x_0 is the measured state: eliminated */
        nu[k] = k < n ? NU : 0;
        nbu[k] = k < n ? nb : 0;
    }
    q->mem[0] = malloc(d_ocp_qp_dim_memsize(n));
    d_ocp_qp_dim_create(n, &q->dim, q->mem[0]);
    d_ocp_qp_dim_set_all(nx, nu, nbx, nbu, ng, ns, &q->dim);
    free(dims);
    q->mem[1] = malloc(d_ocp_qp_memsize(&q->dim));
    d_ocp_qp_create(&q->dim, &q->qp, q->mem[1]);
    q->mem[2] = malloc(d_ocp_qp_sol_memsize(&q->dim));
    d_ocp_qp_sol_create(&q->dim, &q->sol, q->mem[2]);
    q->mem[3] = malloc(d_ocp_qp_ipm_arg_memsize(&q->dim));
    d_ocp_qp_ipm_arg_create(&q->dim, &q->arg, q->mem[3]);
    d_ocp_qp_ipm_arg_set_default((enum hpipm_mode)mode, &q->arg);
    d_ocp_qp_ipm_arg_set_iter_max(&iter_max, &q->arg);
    d_ocp_qp_ipm_arg_set_tol_stat(&tol, &q->arg);
    d_ocp_qp_ipm_arg_set_tol_eq(&tol, &q->arg);
    d_ocp_qp_ipm_arg_set_tol_ineq(&tol, &q->arg);
    d_ocp_qp_ipm_arg_set_tol_comp(&tol, &q->arg);
    d_ocp_qp_ipm_arg_set_ric_alg(&ric_alg, &q->arg);
    d_ocp_qp_ipm_arg_set_pred_corr(&pred_corr, &q->arg);
    q->mem[4] = malloc(d_ocp_qp_ipm_ws_memsize(&q->dim, &q->arg));
    d_ocp_qp_ipm_ws_create(&q->dim, &q->arg, &q->ws, q->mem[4]);
    if (nb > 0)
        for (k = 0; k < n; k++) d_ocp_qp_set_idxbu(k, IDXBU, &q->qp);
    return 0;
}

void rti_free(void *handle) {
    rti_t *h = (rti_t *)handle;
    if (!h) return;
    qp_free(&h->qp[0]);
    qp_free(&h->qp[1]);
    free(h->lb);
    free(h->ub);
    free(h->iw);
    free(h->w);
    free(h);
}

void *rti_create(int n, int mode, int iter_max, double tol, int ric_alg, int pred_corr) {
    rti_t *h = (rti_t *)calloc(1, sizeof(rti_t));
    casadi_int sz_arg, sz_res, sz_iw, sz_w, a2, r2, i2, w2;
    if (!h || n < 1) { free(h); return NULL; }
    h->n = n;
    if (qp_init(&h->qp[0], n, 0, mode, iter_max, tol, ric_alg, pred_corr) ||
        qp_init(&h->qp[1], n, NB, mode, iter_max, tol, ric_alg, pred_corr)) {
        rti_free(h);
        return NULL;
    }
    h->lb = (double *)malloc(sizeof(double) * n * NB);
    h->ub = (double *)malloc(sizeof(double) * n * NB);
    uavdrop_stage_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    uavdrop_term_work(&a2, &r2, &i2, &w2);
    h->iw = (casadi_int *)malloc(sizeof(casadi_int) * (1 + (sz_iw > i2 ? sz_iw : i2)));
    h->w = (casadi_real *)malloc(sizeof(casadi_real) * (1 + (sz_w > w2 ? sz_w : w2)));
    if (sz_arg > 16 || sz_res > 16 || a2 > 16 || r2 > 16) { rti_free(h); return NULL; }
    return h;
}

static void set_stage(struct d_ocp_qp *qp, rti_t *h, int k) {
    if (k > 0) {
        d_ocp_qp_set_A(k, h->A, qp);
        d_ocp_qp_set_Q(k, h->Q, qp);
        d_ocp_qp_set_S(k, h->S, qp);
        d_ocp_qp_set_q(k, h->q, qp);
    }
    d_ocp_qp_set_B(k, h->B, qp);
    d_ocp_qp_set_b(k, h->b, qp);
    d_ocp_qp_set_R(k, h->R, qp);
    d_ocp_qp_set_r(k, h->r, qp);
}

/* xbar (N+1) x NX, ubar N x NU, par (N+1) x NP, row-major; xbar[0] is the measured state.
   Outputs dx (N+1) x NX (dx_0 = 0), du N x NU and
   info = [HPIPM status, interior point iterations, cost at xbar/ubar, bounds active]. */
int rti_solve(void *handle, const double *xbar, const double *ubar, const double *par,
              const double *ulo, const double *uhi, double *dx, double *du, double *info) {
    rti_t *h = (rti_t *)handle;
    int n = h->n, k, i, status = 0, iter = 0, active = 0, which = h->last_active ? 1 : 0;
    int first = which;
    double cost = 0.0, v;
    for (k = 0; k < n; k++) {
        h->argp[0] = xbar + k * NX;
        h->argp[1] = ubar + k * NU;
        h->argp[2] = par + k * NP;
        h->resp[0] = h->A; h->resp[1] = h->B; h->resp[2] = h->xn; h->resp[3] = h->Q;
        h->resp[4] = h->S; h->resp[5] = h->R; h->resp[6] = h->q; h->resp[7] = h->r;
        h->resp[8] = &h->c;
        if (uavdrop_stage(h->argp, h->resp, h->iw, h->w, 0)) return 1;
        for (i = 0; i < NX; i++) h->b[i] = h->xn[i] - xbar[(k + 1) * NX + i];
        for (i = 0; i < NB; i++) {
            h->lb[k * NB + i] = ulo[IDXBU[i]] - ubar[k * NU + IDXBU[i]];
            h->ub[k * NB + i] = uhi[IDXBU[i]] - ubar[k * NU + IDXBU[i]];
        }
        cost += h->c;
        if (first == 0) set_stage(&h->qp[0].qp, h, k);
        set_stage(&h->qp[1].qp, h, k);
        d_ocp_qp_set_lbu(k, h->lb + k * NB, &h->qp[1].qp);
        d_ocp_qp_set_ubu(k, h->ub + k * NB, &h->qp[1].qp);
    }
    h->argp[0] = xbar + n * NX;
    h->argp[1] = par + n * NP;
    h->resp[0] = h->Q; h->resp[1] = h->q; h->resp[2] = &h->c;
    if (uavdrop_term(h->argp, h->resp, h->iw, h->w, 0)) return 1;
    cost += h->c;
    for (i = first; i < 2; i++) {
        d_ocp_qp_set_Q(n, h->Q, &h->qp[i].qp);
        d_ocp_qp_set_q(n, h->q, &h->qp[i].qp);
    }
    for (; which < 2; which++) {
        qp_t *q = &h->qp[which];
        d_ocp_qp_ipm_solve(&q->qp, &q->sol, &q->arg, &q->ws);
        d_ocp_qp_ipm_get_status(&q->ws, &status);
        d_ocp_qp_ipm_get_iter(&q->ws, &iter);
        for (k = 0; k < n; k++) d_ocp_qp_sol_get_u(k, &q->sol, du + k * NU);
        /* Unbounded: is a bound violated? Bounded: is one active (within BOUND_TOL)? */
        active = 0;
        for (k = 0; k < n && !active; k++)
            for (i = 0; i < NB; i++) {
                v = du[k * NU + IDXBU[i]];
                if (!(v > h->lb[k * NB + i] + (which ? BOUND_TOL : -BOUND_TOL) &&
                      v < h->ub[k * NB + i] - (which ? BOUND_TOL : -BOUND_TOL))) {
                    active = 1;
                    break;
                }
            }
        if (which == 1 || !active) break;
    }
    h->last_active = active;
    memset(dx, 0, sizeof(double) * NX);
    for (k = 1; k <= n; k++) d_ocp_qp_sol_get_x(k, &h->qp[which].sol, dx + k * NX);
    info[0] = status;
    info[1] = iter;
    info[2] = cost;
    info[3] = active;
    return 0;
}
"""


class CodegenError(RuntimeError):
    """Generating, compiling or loading the NMPC's C code failed (the caller may fall back)."""


@dataclass(frozen=True)
class CompiledLibrary:
    """A loaded RTI library: the ctypes handle, its path and whether this call compiled it."""

    lib: ctypes.CDLL
    path: Path
    built: bool


def casadi_dirs() -> tuple[Path, Path]:
    """The casadi wheel's library folder and include folder (HPIPM, BLASFEO)."""
    root = Path(ca.__file__).resolve().parent
    return root, root / "include"


def compiler() -> str | None:
    """The C compiler to use: ``$CC`` if set (even when missing), else cc or gcc on PATH."""
    env = os.environ.get("CC")
    if env is not None:
        return shutil.which(env)
    return shutil.which("cc") or shutil.which("gcc")


def compiler_available() -> bool:
    """Whether the compiled path can be taken: a compiler and casadi's HPIPM headers exist."""
    lib_dir, inc = casadi_dirs()
    has_hpipm = (inc / "hpipm_d_ocp_qp_ipm.h").is_file() and any(lib_dir.glob("libhpipm.*"))
    return compiler() is not None and has_hpipm


def cache_dir() -> Path:
    """``$UAVDROP_CACHE``, else ``~/.cache/uavdrop``, else a temporary folder; created, writable."""
    candidates = []
    env = os.environ.get("UAVDROP_CACHE")
    if env:
        candidates.append(Path(env))
    candidates.append(Path.home() / ".cache" / "uavdrop")
    candidates.append(Path(tempfile.gettempdir()) / f"uavdrop-cache-{os.getuid()}")
    for path in candidates:
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if os.access(path, os.W_OK | os.X_OK):
            return path
    raise CodegenError(f"no writable cache folder among {', '.join(map(str, candidates))}")


def generate_sources(spec: OcpSpec) -> dict[str, str]:
    """The C sources of the RTI library: generated model (.c, .h) and driver, by file name."""
    with tempfile.TemporaryDirectory(prefix="uavdrop-cg-") as tmp:
        gen = ca.CodeGenerator(f"{MODEL_BASENAME}.c", {"with_header": True})
        gen.add(stage_linearisation(spec))
        gen.add(terminal_linearisation(spec))
        gen.generate(tmp + os.sep)
        model_c = (Path(tmp) / f"{MODEL_BASENAME}.c").read_text()
        model_h = (Path(tmp) / f"{MODEL_BASENAME}.h").read_text()
    driver = (
        DRIVER_SOURCE.replace("@NB@", str(len(BOUNDED_INPUTS)))
        .replace("@IDXBU@", ", ".join(map(str, BOUNDED_INPUTS)))
        .replace("@NP@", str(NP))
        .replace("@NX@", str(NX))
    )
    return {f"{MODEL_BASENAME}.c": model_c, f"{MODEL_BASENAME}.h": model_h, "rti.c": driver}


def _command(cc: str, sources: list[Path], out: Path) -> list[str]:
    lib_dir, inc = casadi_dirs()
    return [
        cc,
        *CFLAGS,
        f"-I{inc}",
        f"-I{sources[0].parent}",
        *map(str, sources),
        "-o",
        str(out),
        f"-L{lib_dir}",
        "-lhpipm",
        "-lblasfeo",
        f"-Wl,-rpath,{lib_dir}",
        "-lm",
    ]


def library_path(spec: OcpSpec, folder: Path | None = None) -> tuple[Path, dict[str, str]]:
    """Where the library of ``spec`` lives in the cache, keyed by a hash, and its sources."""
    cc = compiler()
    if cc is None or not compiler_available():
        raise CodegenError("no C compiler (set $CC) or no HPIPM headers in the casadi wheel")
    folder = folder or cache_dir()
    sources = generate_sources(spec)
    digest = hashlib.sha256()
    for name in sorted(sources):
        digest.update(name.encode() + b"\0" + sources[name].encode() + b"\0")
    digest.update(" ".join(_command(cc, [Path("x")], Path("y"))).encode())
    digest.update(ca.CasadiMeta.version().encode())
    return folder / f"uavdrop_nmpc_{digest.hexdigest()[:16]}.so", sources


def load_library(spec: OcpSpec, folder: Path | None = None) -> CompiledLibrary:
    """The RTI library of ``spec``, from the cache or compiled into it now (atomically)."""
    path, sources = library_path(spec, folder)
    cc = compiler() or "cc"
    built = False
    if not path.is_file():
        with tempfile.TemporaryDirectory(prefix="uavdrop-build-", dir=path.parent) as tmp:
            src_paths = []
            for name, text in sources.items():
                (Path(tmp) / name).write_text(text)
                if name.endswith(".c"):
                    src_paths.append(Path(tmp) / name)
            tmp_out = Path(tmp) / path.name
            proc = subprocess.run(  # noqa: S603 - fixed argument list, no shell
                _command(cc, src_paths, tmp_out), capture_output=True, text=True, check=False
            )
            if proc.returncode != 0:
                raise CodegenError(f"compiling the NMPC failed ({cc}):\n{proc.stderr[-2000:]}")
            os.replace(tmp_out, path)
        built = True
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as exc:
        raise CodegenError(f"loading {path} failed: {exc}") from exc
    vp, dp = ctypes.c_void_p, ctypes.c_void_p
    lib.rti_create.restype = vp
    lib.rti_create.argtypes = [
        ctypes.c_int,
        ctypes.c_int,
        ctypes.c_int,
        ctypes.c_double,
        ctypes.c_int,
        ctypes.c_int,
    ]
    lib.rti_free.restype = None
    lib.rti_free.argtypes = [vp]
    lib.rti_solve.restype = ctypes.c_int
    lib.rti_solve.argtypes = [vp, dp, dp, dp, dp, dp, dp, dp, dp]
    return CompiledLibrary(lib=lib, path=path, built=built)
