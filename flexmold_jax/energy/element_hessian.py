"""Closed-form element Hessians of the shell energy: exact, and several times faster than autodiff.

:func:`face_hessian` returns what ``jax.hessian`` of
:func:`~flexmold_jax.energy.shell.face_energy` returns (equal to rounding, ~1e-15
relative), built from the chain rule instead of nested autodiff;
:func:`element_hessians_fast` is the batched drop-in for
:func:`~flexmold_jax.energy.hessian.element_hessians`.

Mathematics
-----------
* Stretching ``E_s = f_s(s)``, ``s = (a00, a01, a11)`` the entries of the first
  fundamental form (quadratic forms in the corners, ``grad_v s_k = sum_b T[k,v,b] e_b``
  and ``Hess s_k = K_k kron I3``): ``H_s = J_s^T f_s'' J_s + sum_k f_s'_k K_k kron I3``.
* Bending ``E_b = f_b(II)``, ``f_b`` quadratic in the midedge quantities
  ``II_i = u_i / L_i`` (``u = q . n_g`` trilinear, ``L = |w|``, ``w = n_f + n_g``):
  ``H_b = J_II^T f_b'' J_II + sum_i f_b'_i Hess(II_i)``. On the four vertices
  ``(x_i, x_j, x_k, o_i)`` of edge ``i`` (in that rotated order the vertex weights
  are the same for every edge), with ``d w / d x_l = [z_l]_x``,
  ``r_l = d L / d x_l = w_hat x z_l`` and ``g_l = d II / d x_l``,
  ``Hess(II)`` has the 3x3 blocks::

      [C_ll']_x - (II/L^2) (z_l . z_l') I + (II/L^2) z_l' z_l^T - (1/L) (h_l r_l'^T + r_l h_l'^T)

  with ``h = g - II r / (2L)`` and ``C_ll' = (1/L) sum_t A_t[l,l'] y_t``,
  ``y = (b_g, a_g, q, -II w_hat)``, ``A_t`` the constant antisymmetric weights of
  ``Hess(v . (a x b)) = (c_b c_a^T - c_a c_b^T) kron [v]_x``.
* Pressure ``-p x0 . (x1 x x2) / 6``: corner blocks ``(i, j) = (p/6) [x_k]_x``.

A missing neighbour (``has_nb[i]`` False) contributes exactly zero: its terms
are multiplied by an exact 0 and use a safe stand-in normal.

Evaluation on XLA:CPU
---------------------
3-vectors are tuples of arrays and every quantity is an elementwise expression
(no small-matrix ops); each distinct Hessian entry is an explicit sum of
products with the structural zeros and unit weights folded away in Python.
The three edges of a face share one set of expressions (a leading edge axis),
the corner blocks of ``x0`` follow from translation invariance (the blocks of a
column sum to zero; pressure corrected for), and only the 171 (45 without
bending) distinct entries are computed, then scattered with one gather. Batched,
the faces lie on the contiguous trailing axes, in tiles of ``tile`` faces;
``lax.map`` walks over chunks of ``tile * chunk`` faces so that a chunk's
intermediates stay in cache while the entry loops read them. Shared
intermediates are divided by a traced exact 1.0 (``h / h``): XLA does not
duplicate a division into its consumers, so they are computed once instead of
being re-derived inside every entry's loop (which multiplied both the run time
and the compile time).
"""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .blocked import face_blocks
from .hessian import project_psd
from .shell import FaceRest, ShellParams, Terms, Topology

__all__ = ["face_hessian", "element_hessians_fast", "element_hessians_blocked", "rest_geometry_fast"]


# ------------------------------------------------------------------ 3-vectors as tuples

def _add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _scale(s, a):
    return (s * a[0], s * a[1], s * a[2])


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _sum(xs):
    out = None
    for x in xs:
        if x is not None:
            out = x if out is None else out + x
    return out


def _wsum(terms):
    """sum(w * x) over (python number w, array x), folding zero and unit weights."""
    out = None
    for wt, x in terms:
        if wt == 0 or x is None:
            continue
        if out is None:
            out = x if wt == 1 else (-x if wt == -1 else wt * x)
        elif wt == 1:
            out = out + x
        elif wt == -1:
            out = out - x
        else:
            out = out + wt * x
    return out


def _vwsum(terms):
    return tuple(_wsum([(wt, v[c]) for wt, v in terms]) for c in range(3))


# ([y]_x)[c, d] = sign * y[comp], [y]_x z = y x z
_EPS = {(0, 1): (-1, 2), (0, 2): (1, 1), (1, 0): (1, 2), (1, 2): (-1, 0), (2, 0): (-1, 1), (2, 1): (1, 0)}


def _stvk_derivs(M, A, Es, alpha, beta, scale):
    """Gradient (list) and Hessian (nested list) of ``scale * W(M A)`` w.r.t. the
    variables v of ``A = A0 + sum_k v_k E_k``, ``W(S) = alpha/2 tr(S)^2 + beta tr(S S)``.

    M, A: 2x2 nested lists of arrays; Es: constant 0/1 2x2 matrices.
    """
    r2 = range(2)
    t = _sum(M[i][j] * A[j][i] for i in r2 for j in r2)
    MA = [[M[i][0] * A[0][j] + M[i][1] * A[1][j] for j in r2] for i in r2]
    MAM = [[MA[i][0] * M[0][j] + MA[i][1] * M[1][j] for j in r2] for i in r2]
    tk = [_sum(M[i][j] for i in r2 for j in r2 if E[j][i]) for E in Es]
    grad = [scale * (alpha * t * t_k + 2.0 * beta * _sum(MAM[j][i] for i in r2 for j in r2 if E[i][j]))
            for E, t_k in zip(Es, tk)]
    hess = [[None] * len(Es) for _ in Es]
    for k, Ek in enumerate(Es):
        for l, El in enumerate(Es):
            if l < k:
                hess[k][l] = hess[l][k]
                continue
            # tr(E_k M E_l M) = sum Ek[i][j] M[j][p] El[p][q] M[q][i]
            tr = _sum(M[j][p] * M[q][i] for i in r2 for j in r2 for p in r2 for q in r2 if Ek[i][j] and El[p][q])
            hess[k][l] = scale * (alpha * tk[k] * tk[l] + 2.0 * beta * tr)
    return grad, hess


_E_STRETCH = ([[1, 0], [0, 0]], [[0, 1], [1, 0]], [[0, 0], [0, 1]])  # d a / d (a00, a01, a11)
_E_BEND = ([[1, 1], [1, 1]], [[1, 0], [0, 0]], [[0, 0], [0, 1]])  # d b / d (II0, II1, II2)

# e_b = sum_v _D[b, v] x_v  (e1 = x1 - x0, e2 = x2 - x0)
_D = np.array([[-1, 1, 0], [-1, 0, 1]])
# d s_k / d x_v = sum_b _T[k, v, b] e_b for s = (e1.e1, e1.e2, e2.e2); Hess s_k = _K[k] kron I3
_T = np.zeros((3, 3, 2), dtype=np.int64)
_T[0, :, 0] = 2 * _D[0]
_T[1, :, 0], _T[1, :, 1] = _D[1], _D[0]
_T[2, :, 1] = 2 * _D[1]
_K = np.einsum("kvb,bw->kvw", _T, _D)

# Bending: local vertices (x_i, x_j, x_k, o_i) of edge i, j = i+1, k = i+2 (mod 3).
_CQ = (-2, 1, 1, 0)  # q = x_j + x_k - 2 x_i
_CAG = (0, 1, -1, 0)  # a_g = x_j - x_k
_CBG = (0, 0, -1, 1)  # b_g = o_i - x_k      (n_g = a_g x b_g)
_CAF = (-1, 1, 0, 0)  # a_f = x_j - x_i
_CBF = (-1, 0, 1, 0)  # b_f = x_k - x_i      (n_f = a_f x b_f for every i)


def _w_cross(l, lp):
    """Weights of [y]_x, y = (b_g, a_g, q, -II w_hat), in (L / kappa) C_ll'."""
    anti = lambda ca, cb: cb[l] * ca[lp] - ca[l] * cb[lp]  # noqa: E731
    return (_CAG[l] * _CQ[lp] - _CQ[l] * _CAG[lp], _CQ[l] * _CBG[lp] - _CBG[l] * _CQ[lp],
            anti(_CAG, _CBG), anti(_CAF, _CBF) + anti(_CAG, _CBG))


_PAIRS = [(l, lp) for l in range(4) for lp in range(l, 4)]
_OO = ((0, 1), (0, 2), (1, 2))  # off-diagonal o_i - o_j pairs
# intermediates materialised once per chunk (see the module docstring)
_MZSET = frozenset({"ng", "invL", "wh", "II", "bxq", "z", "r", "g", "sig", "zt", "ht", "ZZ", "C"})
_TRANSLATION = True  # derive the x0 rows of the corner blocks (see _entries)


_ROT = np.array([[0, 1, 2, 3], [1, 2, 0, 4], [2, 0, 1, 5]])  # stencil slots of (x_i, x_j, x_k, o_i)


def _rotated(X):
    """(x_i, x_j, x_k, o_i) of the three edges: 3-tuples of (3, *batch) arrays."""
    return tuple(tuple(jnp.stack([X[_ROT[i, l]][c] for i in range(3)]) for c in range(3)) for l in range(4))


def _edge_normals(rot, nb, nf):
    xi, xj, xk, oi = rot
    ag, bg = _sub(xj, xk), _sub(oi, xk)
    q = _vwsum([(1, xj), (1, xk), (-2, xi)])
    ng = tuple(jnp.where(nb, a, b[None]) for a, b in zip(_cross(ag, bg), nf))  # safe where masked
    return ag, bg, q, ng


def _b_matrix(II, bbar):
    return [[II[0] + II[1] - bbar[..., 0, 0], II[0] - bbar[..., 0, 1]],
            [II[0] - bbar[..., 1, 0], II[0] + II[2] - bbar[..., 1, 1]]]


# ------------------------------------------------------------------ stage 1: shared quantities

def _stage1(X, nb, rest: FaceRest, params: ShellParams, terms: Terms, mz, rot=None) -> dict:
    """Quantities the entries are built from.

    X: list of k vertices, each a 3-tuple of batch arrays; nb: (3, *batch) bool;
    rest leaves (*batch, 2, 2) / (*batch,); mz marks a value to materialise.
    Per-edge arrays have a leading edge axis (length 3).
    """
    mzo = lambda name, t: mz(t) if name in _MZSET else t  # noqa: E731
    mat = params.material
    alpha, beta, h = mat.lame_alpha, mat.lame_beta, mat.h
    M = [[rest.abar_inv[..., a, b] for b in range(2)] for a in range(2)]
    x0, x1, x2 = X[0], X[1], X[2]
    e = (_sub(x1, x0), _sub(x2, x0))
    a01 = _dot(e[0], e[1])
    A = [[_dot(e[0], e[0]) - rest.abar[..., 0, 0], a01 - rest.abar[..., 0, 1]],
         [a01 - rest.abar[..., 1, 0], _dot(e[1], e[1]) - rest.abar[..., 1, 1]]]
    fs1, fs2 = mz(_stvk_derivs(M, A, _E_STRETCH, alpha, beta, 0.25 * h * rest.dA))
    s = {"e": e, "fs1": fs1, "fs2": fs2, "X": X}
    if not terms.bending:
        return s

    nf = _cross(e[0], e[1])
    if rot is None:
        rot = _rotated(X)
    xi, xj, xk, oi = rot
    ag, bg, q, ng = _edge_normals(rot, nb, nf)
    ng = mzo("ng", ng)
    w = tuple(a[None] + b for a, b in zip(nf, ng))
    invL = mzo("invL", 1.0 / jnp.sqrt(_dot(w, w)))
    wh = mzo("wh", _scale(invL, w))
    II = mzo("II", jnp.where(nb, _dot(q, ng) * invL, 0.0))  # (3, *batch)
    bxq, qxa = mzo("bxq", (_cross(bg, q), _cross(q, ag)))
    # d w / d x_l = [z_l]_x: z = (b_f - a_f, -b_f - b_g, a_f - a_g + b_g, a_g)
    z = mzo("z", [_sub(xk, xj), _sub(xi, oi), _sub(oi, xi), ag])
    du = [_scale(-2.0, ng), _add(ng, bxq), _sub(_sub(ng, bxq), qxa), qxa]  # d u / d x_l
    r = mzo("r", [_cross(wh, zl) for zl in z])  # d L / d x_l
    g = mzo("g", [tuple(jnp.where(nb, (du[l][c] - II * r[l][c]) * invL, 0.0) for c in range(3)) for l in range(4)])

    fb1, fb2 = _stvk_derivs(M, _b_matrix([II[i] for i in range(3)], rest.bbar), _E_BEND, alpha, beta,
                            (h**3 / 12.0) * rest.dA)
    kl, fb2 = mz((jnp.where(nb, jnp.stack(fb1), 0.0) * invL, fb2))
    sig, hs = mzo("sig", (kl * II * invL, -0.5 * II * invL))
    zt = mzo("zt", [_scale(sig, zl) for zl in z])
    ht = mzo("ht", [tuple(-kl * (g[l][c] + hs * r[l][c]) for c in range(3)) for l in range(4)])
    ZZ = mzo("ZZ", {pr: _dot(zt[pr[0]], z[pr[1]]) for pr in _PAIRS})
    ys = (bg, ag, q, _scale(-II, wh))
    C = {}
    for l, lp in _PAIRS:
        wts = _w_cross(l, lp)
        if any(wts):
            C[(l, lp)] = _scale(kl, _vwsum(list(zip(wts, ys))))
    C = mzo("C", C)
    # J_II^T f_b'' J_II: d II_i / d x_v = g[(v - i) % 3][:, i] on corner v, g[3][:, i] on o_i
    Gc = [[tuple(g[(v - i) % 3][c][i] for c in range(3)) for v in range(3)] for i in range(3)]
    Nc = mz([[tuple(_sum(fb2[i][j] * Gc[j][v][c] for j in range(3)) for c in range(3)) for v in range(3)]
             for i in range(3)])
    # the same for the corner-o entries, edge-vectorised in local corner order l = (v - i) % 3
    Ncl = mz([tuple(jnp.stack([Nc[i][(i + l) % 3][c] for i in range(3)]) for c in range(3)) for l in range(3)])
    s.update(z=z, zt=zt, r=r, ht=ht, ZZ=ZZ, C=C, Gc=Gc, Nc=Nc, Ncl=Ncl, g=g, fb2=fb2)
    return s


# ------------------------------------------------------------------ stage 2: the entries

def _identity(t):
    return t


def _local(s, l, c, lp, d, i=slice(None)):
    """kappa_i Hess(II_i) local block (l, l') entry (c, d), for edge(s) i."""
    z, zt, r, ht = s["z"], s["zt"], s["r"], s["ht"]
    val = zt[lp][c][i] * z[l][d][i] + ht[l][c][i] * r[lp][d][i] + r[l][c][i] * ht[lp][d][i]
    key = (min(l, lp), max(l, lp))
    if c == d:
        return val - s["ZZ"][key][i]
    if key not in s["C"]:
        return val
    sign, comp = _EPS[(c, d)]
    if l > lp:
        sign = -sign
    y = s["C"][key][comp][i]
    return val + y if sign == 1 else val - y


def _entries(s: dict, params: ShellParams, terms: Terms, mz=_identity):
    """The distinct entries: a function (row, col) -> batch array, for the full (3k, 3k)."""
    e, fs1, fs2, X = s["e"], s["fs1"], s["fs2"], s["X"]
    cc = {}
    derive = terms.bending and _TRANSLATION
    for R in range(9):
        V, c = divmod(R, 3)
        for Q in range(R, 9):
            W, d = divmod(Q, 3)
            if derive and V == 0:
                continue  # from translation invariance, below
            # stretching: sum_{b,b'} Q_VW[b][b'] e_b[c] e_b'[d] + S_VW delta_cd
            t = []
            for b in range(2):
                for bp in range(2):
                    qv = _wsum([(int(_T[k, V, b] * _T[l, W, bp]), fs2[k][l]) for k in range(3) for l in range(3)])
                    if qv is not None:
                        t.append(qv * (e[b][c] * e[bp][d]))
            if c == d:
                t.append(_wsum([(int(_K[k, V, W]), fs1[k]) for k in range(3)]))
            if terms.pressure and V != W and c != d:
                # block (V, W) = (p/6) [x_K]_x for cyclic (V, W, K), its transpose otherwise
                sign, comp = _EPS[(c, d)]
                if (W - V) % 3 != 1:
                    sign = -sign
                t.append((sign / 6.0) * params.p * X[3 - V - W][comp])
            if terms.bending:
                t += [_local(s, (V - i) % 3, c, (W - i) % 3, d, i) for i in range(3)]
                t += [s["Gc"][i][V][c] * s["Nc"][i][W][d] for i in range(3)]
            cc[(R, Q)] = _sum(t)
    if not terms.bending:
        return lambda R, Q: cc[(min(R, Q), max(R, Q))]

    g, fb2 = s["g"], s["fb2"]
    # corner v (local l on edge i) - o_i, vectorised over the edges: (3, *batch)
    co = {(l, c, d): _local(s, l, c, 3, d) + s["Ncl"][l][c] * g[3][d] for l in range(3) for c in range(3)
          for d in range(3)}
    fdiag = jnp.stack([fb2[i][i] for i in range(3)])
    oo = {(c, d): _local(s, 3, c, 3, d) + fdiag * (g[3][c] * g[3][d]) for c in range(3) for d in range(c, 3)}
    pa, pb = [a for a, _ in _OO], [b for _, b in _OO]
    foo = jnp.stack([fb2[a][b] for a, b in _OO])
    oof = {(c, d): foo * (g[3][c][np.array(pa)] * g[3][d][np.array(pb)]) for c in range(3) for d in range(3)}
    co, oo, oof = mz((co, oo, oof))
    if derive:
        # rows of x0 from translation invariance of the elastic energy: the blocks of a
        # column sum to zero over the six vertices (pressure, which is not invariant,
        # is corrected for: sum_V P[V, W] = (p/6) [x_{W+1} - x_{W+2}]_x)
        cc = mz(cc)

        def H(R, Q):  # any entry (R, Q), R, Q not in the row / column of x0 unless derived
            if R > Q:
                R, Q = Q, R
            if Q < 9:
                return cc[(R, Q)]
            V, c = divmod(R, 3)
            i, d = divmod(Q - 9, 3)
            return co[((V - i) % 3, c, d)][i]

        for W in (1, 2, 0):
            for d in range(3):
                for c in range(3):
                    if W == 0 and d < c:
                        continue
                    Q = 3 * W + d
                    val = -_sum(H(3 * V + c, Q) for V in range(1, 6))
                    if terms.pressure and c != d:
                        sign, comp = _EPS[(c, d)]
                        y = _sub(X[(W + 1) % 3], X[(W + 2) % 3])[comp]
                        val = val + (sign / 6.0) * params.p * y
                    cc[(c, Q)] = val

    def get(R, Q):
        if R > Q:
            R, Q = Q, R
        V, c = divmod(R, 3)
        W, d = divmod(Q, 3)
        if W < 3:
            return cc[(R, Q)]
        if V < 3:
            i = W - 3
            return co[((V - i) % 3, c, d)][i]
        i, j = V - 3, W - 3
        if i == j:
            return oo[(min(c, d), max(c, d))][i]
        return oof[(c, d)][_OO.index((i, j))]
    get.groups = (cc, co, oo, oof)
    return get


def _unique_rows(get, terms: Terms, packed: bool = False):
    """The distinct entries as row blocks (list of (r, *batch) arrays) and, for each
    of the (3k)^2 entries in row-major order (of the (3k)(3k+1)/2 upper-triangle
    entries, row-major, if ``packed``), its row in their concatenation."""
    n = 3 * terms.stencil_size
    pieces, index = [], {}

    def add(arr, keys):
        for j, key in enumerate(keys):
            index[key] = sum(p.shape[0] for p in pieces) + j
        pieces.append(arr)
    if not terms.bending:
        for R in range(n):
            for Q in range(R, n):
                add(get(R, Q)[None], [(R, Q)])
    else:
        cc, co, oo, oof = get.groups
        for key, val in cc.items():
            add(val[None], [key])
        for (l, c, d), val in co.items():
            add(val, [((((i + l) % 3) * 3 + c), (3 + i) * 3 + d) for i in range(3)])
        for (c, d), val in oo.items():
            add(val, [((3 + i) * 3 + c, (3 + i) * 3 + d) for i in range(3)])
        for (c, d), val in oof.items():
            add(val, [((3 + i) * 3 + c, (3 + j) * 3 + d) for i, j in _OO])
    pairs = zip(*np.triu_indices(n)) if packed else ((a, b) for a in range(n) for b in range(n))
    perm = np.array([index[(min(a, b), max(a, b))] for a, b in pairs], np.int32)
    return pieces, perm


# ------------------------------------------------------------------ public API

def face_hessian(xs, has_nb, rest: FaceRest, params: ShellParams, terms: Terms):
    """Hessian (3k, 3k) of :func:`~flexmold_jax.energy.shell.face_energy` w.r.t. ``xs.reshape(-1)``.

    Same arguments as ``face_energy`` (one face, unbatched; vmap it for many faces).
    """
    xs = jnp.asarray(xs)
    k = terms.stencil_size
    X = [tuple(xs[v, c] for c in range(3)) for v in range(k)]
    one = params.material.h / params.material.h  # see the module docstring: keeps vmapped XLA code small

    def mz(tree):
        return jax.tree_util.tree_map(lambda a: a / one, tree)
    get = _entries(_stage1(X, jnp.asarray(has_nb), rest, params, terms, mz), params, terms)
    n = 3 * k
    return jnp.stack([jnp.stack([get(a, b) for b in range(n)]) for a in range(n)])


def _rest_tiles(Xr, nb, rot=None) -> FaceRest:
    """FaceRest from rest positions (list of vertex 3-tuples), closed form."""
    e1, e2 = _sub(Xr[1], Xr[0]), _sub(Xr[2], Xr[0])
    a00, a01, a11 = _dot(e1, e1), _dot(e1, e2), _dot(e2, e2)
    det = a00 * a11 - a01 * a01
    abar = jnp.stack([jnp.stack([a00, a01], -1), jnp.stack([a01, a11], -1)], -2)
    inv = jnp.stack([jnp.stack([a11, -a01], -1), jnp.stack([-a01, a00], -1)], -2) / det[..., None, None]
    if len(Xr) > 3:
        nf = _cross(e1, e2)
        _, _, q, ng = _edge_normals(rot if rot is not None else _rotated(Xr), nb, nf)
        w = tuple(a[None] + b for a, b in zip(nf, ng))
        II = jnp.where(nb, _dot(q, ng) / jnp.sqrt(_dot(w, w)), 0.0)
        b = _b_matrix([II[i] for i in range(3)], jnp.zeros(det.shape + (2, 2), det.dtype))
        bbar = jnp.stack([jnp.stack(row, -1) for row in b], -2)
    else:
        bbar = jnp.zeros_like(abar)
    return FaceRest(abar, inv, bbar, 0.5 * jnp.sqrt(det))


def rest_geometry_fast(topo: Topology, V_rest) -> FaceRest:
    """:func:`~flexmold_jax.energy.shell.rest_geometry` in closed form (equal to rounding)."""
    Xs = jnp.asarray(V_rest)[topo.stencil]  # (m, 6, 3)
    return _rest_tiles([tuple(Xs[:, v, c] for c in range(3)) for v in range(6)], topo.has_nb.T)


def _chunk_hessians(xt, nbt, rt, params, terms, rest, packed):
    """One chunk: positions, flags (3, T, tile), rest positions or a FaceRest with
    leaves (T, tile, ...) -> (T, tile, 3k, 3k), or (T, tile, 3k(3k+1)/2) upper
    triangles if ``packed``. With bending the positions are in the rotated per-edge
    layout (4, 3, 3, T, tile) (slot l, component, edge i), else (3, 3, T, tile)
    (vertex, component)."""
    n = 3 * terms.stencil_size
    one = params.material.h / params.material.h  # an exact 1.0 that XLA cannot fold

    def mz(tree):
        return jax.tree_util.tree_map(lambda a: a / one, tree)

    def unpack(a):
        if not terms.bending:
            return [tuple(a[v, c] for c in range(3)) for v in range(3)], None
        rot = tuple(tuple(a[l, c] for c in range(3)) for l in range(4))
        X = [tuple(a[v, c, 0] for c in range(3)) for v in range(3)] + [tuple(a[3, c, i] for c in range(3))
                                                                       for i in range(3)]
        return X, rot

    if rest is None:
        Xr, rr = unpack(rt)
        rest = mz(_rest_tiles(Xr, nbt, rr))
    X, rot = unpack(xt)
    get = _entries(_stage1(X, nbt, rest, params, terms, mz, rot), params, terms, mz)
    pieces, perm = _unique_rows(get, terms, packed)
    U = jnp.concatenate([jnp.moveaxis(p, 0, 1) for p in pieces], axis=1)  # (T, rows, tile)
    T, tile = nbt.shape[1], nbt.shape[2]
    return jnp.transpose(U[:, perm], (0, 2, 1)).reshape((T, tile) + ((-1,) if packed else (n, n)))


@partial(jax.jit, static_argnames=("terms", "project", "tile", "chunk", "packed"))
def element_hessians_fast(x_flat, params: ShellParams, topo: Topology, terms: Terms, project: bool = False,
                          rest: FaceRest | None = None, tile: int = 16, chunk: int = 16, packed: bool = False):
    """Per-element Hessians (m, 3k, 3k), J/m^2: same contract as
    :func:`~flexmold_jax.energy.hessian.element_hessians` (k = 6 with bending, 3 without;
    gravity is linear and adds nothing), computed in closed form.

    Args:
        x_flat: (3n,) positions, m.
        params, topo, terms: as for ``element_hessians``.
        project: clamp each block's negative eigenvalues to zero (``project_psd``).
        rest: optional precomputed per-face :class:`FaceRest` (it depends only on
            the rest shape); by default it is computed from ``params.V_rest``.
        tile, chunk: faces per contiguous tile and tiles per ``lax.map`` step
            (performance only).
        packed: return only the upper triangles, (m, 3k(3k+1)/2) in row-major
            order of ``np.triu_indices(3k)`` (what a symmetric assembly needs).
    """
    fields = _element_fields(x_flat, params.V_rest, topo, rest, terms.bending)
    return _element_block(fields, params.material, params.p, terms, project, tile, chunk, packed)


def _element_fields(x_flat, V_rest, topo: Topology, rest, bending: bool, rows=slice(None)) -> list:
    """What :func:`_element_block` reads per element (of the faces ``rows``): positions
    (m, [3 edges,] slots, 3) in the rotated per-edge layout ``_ROT`` with bending (else the face's
    corners), has_nb (m, 3), then the rest positions in the same layout (``rest`` None) or the four
    FaceRest leaves."""
    idx = (topo.stencil[:, _ROT] if bending else topo.F)[rows]
    leaves = [V_rest[idx]] if rest is None else [a[rows] for a in rest]
    return [x_flat.reshape(-1, 3)[idx], topo.has_nb[rows]] + leaves


def _pad_rows(fields, rows: int) -> list:
    """Pad each array of ``fields`` to ``rows`` rows with copies of its first (a finite stand-in)."""
    m = fields[0].shape[0]
    if rows == m:
        return fields
    return [jnp.concatenate([a, jnp.broadcast_to(a[:1], (rows - m,) + a.shape[1:])]) for a in fields]


def _element_block(fields, material, p, terms, project, tile, chunk, packed):
    """Element Hessians from the per-element fields of :func:`_element_fields`."""
    params = ShellParams(material, p, 0.0, jnp.zeros((0, 3)))  # what the kernels read: material, p
    xe, rest = fields[0], None if len(fields) == 3 else fields[2:]
    m, k = xe.shape[0], terms.stencil_size
    n = 3 * k
    per = tile * chunk
    nc = -(-m // per)
    mp = nc * per
    fields = _pad_rows(fields, mp)  # the padding is dropped at the end
    tiles = lambda a: a.reshape((nc, chunk, tile) + a.shape[1:])  # noqa: E731
    if terms.bending:  # (nc, slot, comp, edge, chunk, tile)
        soa = lambda a: jnp.transpose(tiles(a), (0, 4, 5, 3, 1, 2))  # noqa: E731
    else:  # (nc, vertex, comp, chunk, tile)
        soa = lambda a: jnp.transpose(tiles(a), (0, 3, 4, 1, 2))  # noqa: E731
    xs = [soa(fields[0]), jnp.moveaxis(tiles(fields[1]), 3, 1)]
    if rest is None:
        xs.append(soa(fields[2]))
        body = lambda a: _chunk_hessians(a[0], a[1], a[2], params, terms, None, packed and not project)  # noqa: E731
    else:
        xs.append(FaceRest(*[tiles(a) for a in fields[2:]]))
        body = lambda a: _chunk_hessians(a[0], a[1], None, params, terms, a[2], packed and not project)  # noqa: E731
    He = jax.lax.map(body, tuple(xs))
    if packed and not project:
        return He.reshape(mp, -1)[:m]
    He = He.reshape(mp, n, n)[:m]
    if project:
        He = jax.vmap(project_psd)(He)
    return He[:, *np.triu_indices(n)] if packed else He


BLOCK = 1024  # faces per call of element_hessians_blocked's kernel (a multiple of tile * chunk = 256)
_element_block_jit = jax.jit(_element_block, static_argnames=("terms", "project", "tile", "chunk", "packed"))


def element_hessians_blocked(x_flat, params: ShellParams, topo: Topology, terms: Terms, project: bool = False,
                             rest: FaceRest | None = None, packed: bool = False, block: int = BLOCK,
                             join: bool = True):
    """:func:`element_hessians_fast` (same arguments, same values) in blocks of ``block`` faces.

    The kernel is compiled for the block's shape only, so it is compiled once for every mesh
    (per ``terms``, ``project``, ``packed``) instead of once per mesh: a new mesh, such as
    another resolution, an interior sub-problem or a test case, recompiles only the small
    programs that cut the faces into blocks (the last one padded with copies of face 0) and
    join the results, not the element Hessians (about 6 s each on this machine). Called
    eagerly, one kernel call per block; not for use inside ``jax.jit``. ``join=False`` returns
    the list of blocks, the last one padded (for a consumer that joins them inside its own
    program, which saves a copy).
    """
    kterms = Terms(terms.bending, terms.pressure, False)  # gravity is linear: no Hessian, no separate compile
    out = [_element_block_jit(_block_fields(x_flat, params.V_rest, topo, rest, terms.bending, r),
                              params.material, params.p, kterms, project, 16, 16, packed)
           for r, _ in face_blocks(topo.F.shape[0], block)]
    return _join(out, topo.F.shape[0]) if join else out


_block_fields = jax.jit(_element_fields, static_argnames="bending")  # one small gather program per mesh


@partial(jax.jit, static_argnames="m")
def _join(blocks, m):
    return jnp.concatenate(blocks)[:m]
