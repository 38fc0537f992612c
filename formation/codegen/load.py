"""A compiled library of generated dynamics, loaded with ctypes and called on NumPy arrays.

The C kernel will call the same symbols through ``dlopen``/``dlsym``; this class
is the Python side of that ABI (documented in :mod:`formation.codegen`), used by
the tests and the benchmark.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from .build import ABI_VERSION
from .errors import CodegenUnavailable

__all__ = ["GeneratedDynamics"]

_P = ctypes.POINTER(ctypes.c_double)


def _in(x: np.ndarray, n: int, label: str) -> np.ndarray:
    x = np.ascontiguousarray(x, dtype=float)
    if x.shape != (n,):
        raise ValueError(f"{label}: expected shape ({n},), got {x.shape}")
    return x


def _ptr(x: np.ndarray):
    return x.ctypes.data_as(_P)


class GeneratedDynamics:
    """One model's generated RNEA, ABA and frame kinematics.

    Attributes:
        path: the shared library.
        key: the model key it was compiled for (its file name).
        nv: velocity coordinates.
        nq: entries of formation's ``q`` (a continuous joint's angle; a root's Pinocchio
            coordinates): nv, or nv + 1 with a root.
        nframes: frames whose kinematics it has, indexed as they were given.
    """

    def __init__(self, path: Path, key: str | None = None) -> None:
        self.path = Path(path)
        try:
            self._lib = ctypes.CDLL(str(self.path))
        except OSError as error:
            raise CodegenUnavailable(f"cannot load generated dynamics {self.path}: {error}") from None
        lib = self._lib
        lib.formation_abi_version.restype = ctypes.c_int
        lib.formation_model_key.restype = ctypes.c_char_p
        lib.formation_nv.restype = ctypes.c_int
        lib.formation_nq.restype = ctypes.c_int
        lib.formation_nframes.restype = ctypes.c_int
        if lib.formation_abi_version() != ABI_VERSION:
            raise CodegenUnavailable(
                f"{self.path}: ABI version {lib.formation_abi_version()}, this formation expects {ABI_VERSION}"
            )
        self.key = lib.formation_model_key().decode()
        if key is not None and self.key != key:
            raise CodegenUnavailable(f"{self.path} was compiled for model {self.key}, not {key}")
        self.nv, self.nq, self.nframes = lib.formation_nv(), lib.formation_nq(), lib.formation_nframes()
        for name in ("formation_rnea", "formation_aba"):
            getattr(lib, name).argtypes = [_P, _P, _P, _P]
            getattr(lib, name).restype = None
        lib.formation_rnea_polarised.argtypes = [_P] * 5
        lib.formation_rnea_polarised.restype = None
        lib.formation_frame.argtypes = [ctypes.c_int, _P, _P, _P, _P, _P]
        lib.formation_frame.restype = ctypes.c_int
        lib.formation_frame_pose.argtypes = [ctypes.c_int, _P, _P, _P, _P, _P, _P]
        lib.formation_frame_pose.restype = ctypes.c_int
        lib.formation_lanes.restype = ctypes.c_int
        if self.nq == self.nv:  # (a model with a root has no plant step and no lanes: the ABI says why)
            lib.formation_integrate.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_double, _P, _P, _P, _P, _P]
            lib.formation_integrate.restype = None
            for name in ("formation_aba_4",):
                getattr(lib, name).argtypes = [_P] * 4
            lib.formation_rnea_polarised_4.argtypes = [_P] * 5
            lib.formation_integrate_4.argtypes = lib.formation_integrate.argtypes
            for name in ("formation_aba_4", "formation_rnea_polarised_4", "formation_integrate_4"):
                getattr(lib, name).restype = None
        #: robots per lane call (4), or 0 when this CPU or this model has no lane code (formation.codegen.lanes)
        self.lanes = lib.formation_lanes()

    def rnea(self, q, v, a) -> np.ndarray:
        """``τ = H(q) a + C(q, v) v + G(q)`` (nv,), eq. 1, armature included."""
        return self._call(self._lib.formation_rnea, self._joints_in, q=q, v=v, a=a)

    def aba(self, q, v, tau) -> np.ndarray:
        """``q̈ = H(q)⁻¹ (τ − C(q, v) v − G(q))`` (nv,)."""
        return self._call(self._lib.formation_aba, self._joints_in, q=q, v=v, tau=tau)

    def rnea_polarised(self, q, v, w, a) -> np.ndarray:
        """``H(q) a + C(q, v) w + G(q)`` (nv,) in one call (formation.fast's polarisation identity;
        with a root, Pinocchio's C written out)."""
        return self._call(self._lib.formation_rnea_polarised, self._joints_in, q=q, v=v, w=w, a=a)

    def _joints_in(self, x, label: str) -> np.ndarray:
        """One robot's configuration (nq,) for ``label`` q, else an (nv,) vector, checked."""
        return _in(x, self.nq if label == "q" else self.nv, label)

    @staticmethod
    def _call(symbol, read, **inputs) -> np.ndarray:
        """``symbol(inputs..., out)`` of the ABI: each input read (checked, laid out) by ``read`` in order, under its
        name; the result as the last input is laid out."""
        arrays = [read(x, label) for label, x in inputs.items()]
        out = np.empty_like(arrays[-1])
        symbol(*(_ptr(x) for x in arrays), _ptr(out))
        return out

    @staticmethod
    def _integrate(symbol, read, q, v, u, h, substeps, rk4, viscous, coulomb) -> tuple[np.ndarray, np.ndarray]:
        """``formation_integrate`` (or its lanes'): each input read by ``read``; new copies of ``q``, ``v``, advanced."""
        q, v, u = read(q, "q").copy(), read(v, "v").copy(), read(u, "u")
        if (viscous is None) != (coulomb is None):
            raise ValueError("viscous and coulomb: both or neither")
        fv = None if viscous is None else read(viscous, "viscous")
        fc = None if coulomb is None else read(coulomb, "coulomb")
        symbol(
            1 if rk4 else 0, int(substeps), float(h), _ptr(u),
            None if fv is None else _ptr(fv), None if fc is None else _ptr(fc), _ptr(q), _ptr(v),
        )
        return q, v

    def integrate(self, q, v, u, *, h: float, substeps: int = 1, rk4: bool = True, viscous=None, coulomb=None):
        """One control period with the torque ``u`` (nv,) held: ``substeps`` RK4 or semi-implicit Euler steps of ``h`` s.

        With ``viscous``/``coulomb`` (nv,), the torque at each stage is ``u − F_v q̇ − F_c sign(q̇)``.
        Returns the new ``(q, v)``, rad and rad/s (nv,) each; the inputs are not changed.

        Raises:
            CodegenUnavailable: a model with a root (its configuration is stepped on its group by the
                compiled loop, not by the library).
        """
        if self.nq != self.nv:
            raise CodegenUnavailable(f"{self.path}: a model with a root has no generated plant step")
        return self._integrate(self._lib.formation_integrate, self._joints_in, q, v, u, h, substeps, rk4, viscous, coulomb)

    # -- four robots per call (formation.codegen.lanes): arrays (4, nv), one robot per row -------------

    def _lanes_in(self, x, label: str) -> np.ndarray:
        """(4, nv) robot rows as the lane-minor (nv, 4) block the C functions take."""
        if self.lanes == 0:
            raise CodegenUnavailable(f"{self.path}: no lane code on this CPU or for this model")
        x = np.asarray(x, dtype=float)
        if x.shape != (4, self.nv):
            raise ValueError(f"{label}: expected shape (4, {self.nv}), got {x.shape}")
        return np.ascontiguousarray(x.T)

    def aba_lanes(self, q, v, tau) -> np.ndarray:
        """:meth:`aba` of four robots at once: rows of ``q``, ``v``, ``tau`` (4, nv); returns q̈ (4, nv)."""
        return self._call(self._lib.formation_aba_4, self._lanes_in, q=q, v=v, tau=tau).T.copy()

    def rnea_polarised_lanes(self, q, v, w, a) -> np.ndarray:
        """:meth:`rnea_polarised` of four robots at once (rows, (4, nv) each)."""
        return self._call(self._lib.formation_rnea_polarised_4, self._lanes_in, q=q, v=v, w=w, a=a).T.copy()

    def integrate_lanes(self, q, v, u, *, h: float, substeps: int = 1, rk4: bool = True, viscous=None, coulomb=None):
        """:meth:`integrate` of four robots at once (rows, (4, nv) each); returns the new ``(q, v)``, (4, nv) each."""
        q, v = self._integrate(self._lib.formation_integrate_4, self._lanes_in, q, v, u, h, substeps, rk4, viscous, coulomb)
        return q.T.copy(), v.T.copy()

    def _frame_index(self, k: int) -> int:
        if not 0 <= k < self.nframes:
            raise IndexError(f"frame {k}: this library has frames 0..{self.nframes - 1}")
        return k

    def frame_terms(self, k: int, q, v) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Frame k's origin ``p`` (3,), ``J`` (3, nv: ``ṗ = J v``) and ``J̇`` (3, nv), base frame, m and m/rad."""
        n = self.nv
        q, v = _in(q, self.nq, "q"), _in(v, n, "v")
        p, J, Jdot = np.empty(3), np.empty((3, n), order="F"), np.empty((3, n), order="F")
        self._lib.formation_frame(self._frame_index(k), _ptr(q), _ptr(v), _ptr(p), _ptr(J), _ptr(Jdot))
        return p, J, Jdot

    def frame_pose(self, k: int, q, v) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Frame k's rotation ``R`` (3, 3) and origin ``p`` (3,) in the base frame, its LOCAL Jacobian (6, nv) and its rate."""
        n = self.nv
        q, v = _in(q, self.nq, "q"), _in(v, n, "v")
        R, p = np.empty((3, 3), order="F"), np.empty(3)
        J, Jdot = np.empty((6, n), order="F"), np.empty((6, n), order="F")
        self._lib.formation_frame_pose(
            self._frame_index(k), _ptr(q), _ptr(v), _ptr(R), _ptr(p), _ptr(J), _ptr(Jdot)
        )
        return R, p, J, Jdot

    def __repr__(self) -> str:
        return f"GeneratedDynamics(nv={self.nv}, nq={self.nq}, nframes={self.nframes}, path={str(self.path)!r})"
