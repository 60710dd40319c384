"""Wind field of the world: mean profile + frozen turbulence + scheduled events.

The wind at a point ``(x, z)`` (m, in the model's plane: ``x`` downwind, ``z``
up) and time ``t`` (s) is

    along(z, t)  = U(z) + dU_events(t) + u'(x - V_hub t, z)
    normal(z, t) =        dW_events(t) + w'(x - V_hub t, z)
    v            = along * d(t) + normal * n(t),   v_x scaled by cos(theta(t))

with ``U(z)`` from ``magnus_mpc.site.WindProfile`` (one definition of the mean
wind for the optimizer and the world), ``d = (cos a, sin a)`` the mean-wind
direction at the slope ``a(t)`` (profile slope + slope events) and
``n = (-sin a, cos a)`` its normal. ``theta(t)`` is a horizontal direction
change out of the plane (IEC EDC shape); the 2-D model sees only the in-plane
part ``cos(theta) v_x`` of the horizontal wind.

Turbulence (``u'`` longitudinal, ``w'`` vertical) is synthesized once per run
by the spectral (Veers) method on a grid of heights and of the advection
coordinate ``xi = x - V_hub t`` (Taylor's frozen hypothesis with the hub-height
mean speed ``V_hub``, advected along ``x``; for a sloped mean wind the along-slope
advection differs by ``1 - cos(slope)``, 3.4 % at 15 deg, which is neglected).
The one-sided spectra are IEC 61400-1:

- ``kaimal`` (Ed. 3, Annex C): ``S_k(f) = 4 s_k^2 (L_k/V) / (1 + 6 f L_k/V)^(5/3)``
  with ``L_u = 8.1 Lambda_1``, ``L_w = 0.66 Lambda_1``, ``s_w = 0.5 s_u``,
  ``Lambda_1 = 0.7 z`` below 60 m and 42 m above.
- ``von_karman`` (Ed. 2, Annex B, isotropic): ``S_u = 4 s^2 (L/V) / (1 + 70.8 (f L/V)^2)^(5/6)``,
  ``S_w = 2 s^2 (L/V) (1 + 188.4 (f L/V)^2) / (1 + 70.8 (f L/V)^2)^(11/6)``,
  ``L = 3.5 Lambda_1`` with Ed. 2's ``Lambda_1 = 0.7 z`` below 30 m and 21 m above,
  ``s_w = s_u``.

The vertical coherence is the IEC exponential model
``Coh(r, f) = exp(-12 sqrt((f r / V_hub)^2 + (0.12 r / L_c)^2))``, ``L_c = 8.1
Lambda_1(z_hub)`` (Ed. 3). IEC states it for the longitudinal component; the
vertical component uses the same model here (a stated choice: it keeps ``w'``
spatially smooth instead of white across heights). Because the heights lie on
a line, this kernel is exactly that of a first-order Markov chain in ``z``, so
the Cholesky factor of the coherence matrix is applied by a recursion over
heights, vectorized over all frequencies (no per-frequency factorization).
Phases are uniform random (magnitudes deterministic), and the discrete
spectrum is scaled so that each height's variance equals the target
``s_k^2`` exactly over the resolved band (as TurbSim and pyconturb do).

The field is periodic in ``xi`` (FFT synthesis); its length covers the
requested ``x`` range plus the distance the air travels in the run, so no
point of the run sees it repeat. Heights outside ``[0, z_max]`` are clamped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy import fft as sp_fft

from magnus_mpc.params import check_range, check_types
from magnus_mpc.site import WindProfile

__all__ = [
    "EVENT_KINDS",
    "TURBULENCE_MODELS",
    "TurbulenceConfig",
    "WindConfig",
    "WindEvent",
    "WindField",
    "eog_iec",
    "iec_lambda1",
    "kaimal_psd",
    "realized_statistics",
    "von_karman_psd",
]

TURBULENCE_MODELS: tuple[str, ...] = ("kaimal", "von_karman")
EVENT_KINDS: tuple[str, ...] = ("eog", "gust", "ramp", "slope", "direction")
GUST_COMPONENTS: tuple[str, ...] = ("along", "vertical")


# ----- spectra -----------------------------------------------------------------------------
def iec_lambda1(z: np.ndarray | float, edition: int = 3) -> np.ndarray:
    """IEC 61400-1 longitudinal turbulence scale parameter ``Lambda_1`` at height ``z`` (m), m.

    Ed. 3: ``0.7 z`` below 60 m, 42 m above. Ed. 2: ``0.7 z`` below 30 m, 21 m above.
    """
    cap = 60.0 if edition == 3 else 30.0
    return 0.7 * np.minimum(np.asarray(z, dtype=float), cap)


def kaimal_psd(f: np.ndarray, sigma: float, length_m: np.ndarray | float,
               v_hub: float) -> np.ndarray:
    """Kaimal one-sided PSD, (m/s)^2/Hz, at frequencies ``f`` (Hz).

    ``sigma`` m/s, integral length ``length_m`` m (``L_k``), mean speed ``v_hub`` m/s.
    """
    tau = np.asarray(length_m, dtype=float) / v_hub
    f = np.asarray(f, dtype=float)
    return 4.0 * sigma**2 * tau / (1.0 + 6.0 * f * tau) ** (5.0 / 3.0)


def von_karman_psd(f: np.ndarray, sigma: float, length_m: np.ndarray | float, v_hub: float,
                   component: Literal["u", "w"] = "u") -> np.ndarray:
    """Von Kármán one-sided PSD, (m/s)^2/Hz (IEC Ed. 2 form), longitudinal or vertical."""
    tau = np.asarray(length_m, dtype=float) / v_hub
    f = np.asarray(f, dtype=float)
    ft2 = (f * tau) ** 2
    if component == "u":
        return 4.0 * sigma**2 * tau / (1.0 + 70.8 * ft2) ** (5.0 / 6.0)
    return 2.0 * sigma**2 * tau * (1.0 + 188.4 * ft2) / (1.0 + 70.8 * ft2) ** (11.0 / 6.0)


# ----- configuration -----------------------------------------------------------------------
@dataclass(frozen=True)
class TurbulenceConfig:
    """Turbulence of the field (IEC 61400-1 parameters).

    Attributes
    ----------
    intensity : float
        Longitudinal turbulence intensity ``sigma_u / V_hub``, dimensionless, in [0, 1];
        0 = no turbulence.
    model : {"kaimal", "von_karman"}
        Spectrum and component ratios (see the module docstring).
    z_hub_m : float
        Height of ``V_hub`` (advection speed, ``sigma_u = intensity V_hub``) and of the
        coherence scale ``L_c``, m (> 0). Default 300 m, mid-height of the study's cycles.
    sigma_w_ratio : float or None
        ``sigma_w / sigma_u``; ``None`` = the model's IEC value (0.5 Kaimal, 1 von Kármán).
    lambda1_m : float or None
        Override of the scale parameter ``Lambda_1`` (all heights), m; ``None`` = IEC by height.
    coherent : bool
        Apply the vertical coherence (``False``: heights independent; for tests).
    dt_s : float
        Resolution of the frozen field in advected time, s (``dxi = V_hub dt_s``); the
        highest resolved frequency is ``1 / (2 dt_s)``.
    dz_m : float
        Height spacing of the synthesis grid, m.
    z_max_m : float
        Top of the grid, m (heights above are clamped to it).
    x_min_m, x_max_m : float
        Range of ``x`` the run may visit without the field repeating, m.
    """

    intensity: float = 0.0
    model: Literal["kaimal", "von_karman"] = "kaimal"
    z_hub_m: float = 300.0
    sigma_w_ratio: float | None = None
    lambda1_m: float | None = None
    coherent: bool = True
    dt_s: float = 0.1
    dz_m: float = 5.0
    z_max_m: float = 1000.0
    x_min_m: float = -100.0
    x_max_m: float = 1700.0

    def __post_init__(self) -> None:
        o = "TurbulenceConfig"
        check_types(self)
        check_range(o, "intensity", self.intensity, 0.0, 1.0)
        if self.model not in TURBULENCE_MODELS:
            raise ValueError(f"{o}.model = {self.model!r} is not one of "
                             f"{', '.join(TURBULENCE_MODELS)}")
        check_range(o, "z_hub_m", self.z_hub_m, 0.0, 1e4, lo_open=True)
        if self.sigma_w_ratio is not None:
            check_range(o, "sigma_w_ratio", self.sigma_w_ratio, 0.0, 2.0)
        if self.lambda1_m is not None:
            check_range(o, "lambda1_m", self.lambda1_m, 0.0, 1e4, lo_open=True)
        check_range(o, "dt_s", self.dt_s, 0.005, 5.0)
        check_range(o, "dz_m", self.dz_m, 0.5, 200.0)
        check_range(o, "z_max_m", self.z_max_m, self.dz_m, 1e4)
        check_range(o, "x_min_m", self.x_min_m, -1e5, 1e5)
        check_range(o, "x_max_m", self.x_max_m, self.x_min_m, 1e5, lo_open=True)

    def sigma_u_m_s(self, profile: WindProfile) -> float:
        """``sigma_u = intensity V_hub`` over the mean ``profile`` (its speed at ``z_hub_m``),
        m/s."""
        return self.intensity * float(profile.speed(self.z_hub_m))

    @property
    def sigma_ratio_w(self) -> float:
        """``sigma_w / sigma_u`` in effect, dimensionless."""
        if self.sigma_w_ratio is not None:
            return float(self.sigma_w_ratio)
        return 0.5 if self.model == "kaimal" else 1.0

    def lambda1(self, z: np.ndarray | float) -> np.ndarray:
        """Scale parameter ``Lambda_1`` at height ``z`` (m; floored at 1 m), m."""
        if self.lambda1_m is not None:
            return np.full_like(np.asarray(z, dtype=float), self.lambda1_m)
        ed = 3 if self.model == "kaimal" else 2
        return iec_lambda1(np.maximum(np.asarray(z, dtype=float), 1.0), ed)

    def length_scales(self, z: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Spectral length scales ``(L_u, L_w)`` at height ``z``, m."""
        lam = self.lambda1(z)
        if self.model == "kaimal":
            return 8.1 * lam, 0.66 * lam
        return 3.5 * lam, 3.5 * lam

    def coherence_length(self) -> float:
        """IEC coherence scale ``L_c = 8.1 Lambda_1(z_hub)`` (Ed. 3), m."""
        if self.lambda1_m is not None:
            return 8.1 * self.lambda1_m
        return float(8.1 * iec_lambda1(self.z_hub_m, 3))


@dataclass(frozen=True)
class WindEvent:
    """A scheduled change of the wind, uniform in space.

    Attributes
    ----------
    kind : {"eog", "gust", "ramp", "slope", "direction"}
        ``eog``: IEC extreme operating gust on the along-wind speed,
        ``dU = -0.37 V_gust sin(3 pi tau/T) (1 - cos(2 pi tau/T))``;
        ``gust``: 1-cosine gust ``dU = A/2 (1 - cos(2 pi tau/T))`` on the ``component``;
        ``ramp``: speed change ``A`` spread linearly over ``T`` and kept afterwards;
        ``slope``: slope change ``A`` deg, linear over ``T``, kept;
        ``direction``: horizontal direction change ``A`` deg out of the plane with the
        IEC EDC shape ``theta = A/2 (1 - cos(pi tau/T))``, kept (``tau = t - t_start_s``).
    t_start_s : float
        Start time, s (>= 0).
    duration_s : float
        Duration ``T``, s (> 0). The IEC EOG uses 10.5 s.
    magnitude : float or None
        ``A``: m/s for ``gust`` / ``ramp``, deg for ``slope`` / ``direction``; for ``eog``
        the gust amplitude ``V_gust`` in m/s, or ``None`` = the IEC formula.
    component : {"along", "vertical"}
        Component the ``gust`` acts on.
    v_ref_m_s : float
        IEC reference wind speed of the class for the EOG formula, m/s (class I: 50).
    diameter_m : float
        Characteristic size ``D`` in the EOG formula, m (the cylinder's length, 21 m).
    """

    kind: str
    t_start_s: float
    duration_s: float = 10.5
    magnitude: float | None = None
    component: str = "along"
    v_ref_m_s: float = 50.0
    diameter_m: float = 21.0

    def __post_init__(self) -> None:
        o = "WindEvent"
        check_types(self)
        if self.kind not in EVENT_KINDS:
            raise ValueError(f"{o}.kind = {self.kind!r} is not one of {', '.join(EVENT_KINDS)}")
        check_range(o, "t_start_s", self.t_start_s, 0.0, 1e7)
        check_range(o, "duration_s", self.duration_s, 0.0, 1e7, lo_open=True)
        if self.component not in GUST_COMPONENTS:
            raise ValueError(f"{o}.component = {self.component!r} is not one of "
                             f"{', '.join(GUST_COMPONENTS)}")
        if self.magnitude is None:
            if self.kind != "eog":
                raise ValueError(f"{o}.magnitude is required for kind {self.kind!r}")
        else:
            lim = 45.0 if self.kind == "slope" else 90.0 if self.kind == "direction" else 40.0
            check_range(o, "magnitude", self.magnitude, -lim, lim)
        check_range(o, "v_ref_m_s", self.v_ref_m_s, 0.0, 100.0, lo_open=True)
        check_range(o, "diameter_m", self.diameter_m, 0.0, 1e3, lo_open=True)

    @property
    def t_end_s(self) -> float:
        """End time, s."""
        return self.t_start_s + self.duration_s


def eog_iec(v_hub: float, sigma1: float, v_ref: float = 50.0, diameter: float = 21.0,
            lambda1: float = 42.0) -> float:
    """IEC 61400-1 Ed. 3 EOG amplitude ``V_gust`` (m/s).

    ``V_gust = min(1.35 (V_e1 - V_hub), 3.3 sigma1 / (1 + 0.1 D / Lambda_1))`` with
    ``V_e1 = 0.8 * 1.4 V_ref``; speeds m/s, lengths m.
    """
    v_e1 = 0.8 * 1.4 * v_ref
    return min(1.35 * (v_e1 - v_hub), 3.3 * sigma1 / (1.0 + 0.1 * diameter / lambda1))


@dataclass(frozen=True)
class WindConfig:
    """Everything that defines a wind field except the run's duration and seed.

    Attributes
    ----------
    profile : WindProfile
        Mean wind (speed, shear law, slope).
    turbulence : TurbulenceConfig
        Turbulence parameters and synthesis grid.
    events : tuple of WindEvent
        Scheduled gusts, ramps, slope and direction changes.
    """

    profile: WindProfile = field(default_factory=WindProfile)
    turbulence: TurbulenceConfig = field(default_factory=TurbulenceConfig)
    events: tuple[WindEvent, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "events", tuple(self.events))
        for ev in self.events:
            if not isinstance(ev, WindEvent):
                raise ValueError(f"WindConfig.events must hold WindEvent objects, got {ev!r}")


# ----- the field ---------------------------------------------------------------------------
class WindField:
    """A realized wind field for one run.

    Parameters
    ----------
    config
        Profile, turbulence and events.
    duration_s
        Length of the run, s (> 0); every event must lie inside ``[0, duration_s]``.
    rng
        ``numpy.random.Generator`` or an integer seed (the only source of randomness).

    Notes
    -----
    Synthesis happens here, once. Sampling (``sample``, ``sample_point``) is pure.
    """

    def __init__(self, config: WindConfig | None = None, duration_s: float = 600.0,
                 rng: np.random.Generator | int | None = 0) -> None:
        self.config = config if config is not None else WindConfig()
        check_range("WindField", "duration_s", duration_s, 0.0, 1e6, lo_open=True)
        self.duration_s = float(duration_s)
        prof, turb = self.config.profile, self.config.turbulence
        for i, ev in enumerate(self.config.events):
            if ev.t_end_s > self.duration_s + 1e-9:
                raise ValueError(
                    f"WindField: event {i} ({ev.kind}) spans [{ev.t_start_s:g}, "
                    f"{ev.t_end_s:g}] s, outside the run [0, {self.duration_s:g}] s"
                )
        if isinstance(rng, np.random.Generator):
            gen = rng
        else:
            gen = np.random.default_rng(rng)
        self.v_hub = float(prof.speed(turb.z_hub_m))
        self.sigma_u = turb.sigma_u_m_s(prof)
        self.sigma_w = turb.sigma_ratio_w * self.sigma_u
        self._slope0 = math.radians(prof.slope_deg)
        self._events = self._prepare_events()
        # synthesis grid
        self.dz = turb.dz_m
        self.z_levels = np.arange(0.0, turb.z_max_m + 0.5 * turb.dz_m, turb.dz_m)
        self.dxi = self.v_hub * turb.dt_s
        span = (turb.x_max_m - turb.x_min_m) + self.v_hub * (self.duration_s + 10.0)
        self.n_xi = int(sp_fft.next_fast_len(math.ceil(span / self.dxi) + 2, real=True))
        if self.n_xi % 2:
            self.n_xi += 1
        self.xi0 = turb.x_min_m - self.v_hub * (self.duration_s + 5.0)
        self._u: np.ndarray | None = None
        self._w: np.ndarray | None = None
        if self.sigma_u > 0.0:
            self._u, self._w = self._synthesize(gen)
        # scalar fast path constants
        self._uniform = float(prof.speed_m_s) if prof.kind == "uniform" else None
        self._has_turb = self._u is not None
        self._nz = len(self.z_levels)
        self._zmax = float(self.z_levels[-1])
        self._mv = self._grid_views()
        self._cos_sin0 = (math.cos(self._slope0), math.sin(self._slope0))

    def _grid_views(self) -> tuple[memoryview, memoryview] | None:
        # memoryviews of the float32 grids: indexing one gives a Python float (exact) in
        # half the time of a NumPy scalar lookup plus float()
        if self._u is None or self._w is None:
            return None
        return memoryview(self._u), memoryview(self._w)

    def __getstate__(self) -> dict:
        # memoryviews do not pickle; rebuilt from the grids by __setstate__
        state = dict(self.__dict__)
        state["_mv"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._mv = self._grid_views()

    # --- synthesis -------------------------------------------------------------------------
    def frequencies(self) -> np.ndarray:
        """Frequencies of the synthesis (advected time), Hz, without 0 and Nyquist."""
        dt = self.dxi / self.v_hub
        return np.arange(1, self.n_xi // 2) / (self.n_xi * dt)

    def target_psd(self, f: np.ndarray, z: float, component: Literal["u", "w"] = "u"
                   ) -> np.ndarray:
        """Target one-sided PSD of ``u'`` or ``w'`` at height ``z`` (m), (m/s)^2/Hz."""
        turb = self.config.turbulence
        L_u, L_w = turb.length_scales(z)
        L = L_u if component == "u" else L_w
        sig = self.sigma_u if component == "u" else self.sigma_w
        if turb.model == "kaimal":
            return kaimal_psd(f, sig, L, self.v_hub)
        return von_karman_psd(f, sig, L, self.v_hub, component)

    def integral_length(self, z: float, component: Literal["u", "w"] = "u") -> float:
        """Target integral length scale ``S(0) V / (4 sigma^2)`` of a component at ``z``, m."""
        L_u, L_w = self.config.turbulence.length_scales(z)
        return float(L_u if component == "u" else L_w)

    def _synthesize(self, gen: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        turb = self.config.turbulence
        f = self.frequencies()
        df = f[0]
        n = self.n_xi
        zl = self.z_levels
        dzs = np.diff(zl)
        a = 12.0 * np.sqrt((f / self.v_hub) ** 2 + (0.12 / turb.coherence_length()) ** 2)
        out = []
        for comp in ("u", "w"):
            sig = self.sigma_u if comp == "u" else self.sigma_w
            if sig == 0.0:
                out.append(np.zeros((len(zl), n), dtype=np.float32))
                continue
            phases = gen.random((len(zl), len(f)), dtype=np.float64)
            e = np.exp(2j * np.pi * phases).astype(np.complex64)
            if turb.coherent:
                y = e
                for i in range(1, len(zl)):
                    rho = np.exp(-a * dzs[i - 1]).astype(np.float32)
                    y[i] = rho * y[i - 1] + np.sqrt(1.0 - rho * rho) * y[i]
            else:
                y = e
            spec = np.empty((len(zl), len(f)), dtype=np.float64)
            for i, z in enumerate(zl):
                s = self.target_psd(f, float(z), comp)
                spec[i] = s * (sig**2 / (s.sum() * df))
            amp = (n * np.sqrt(spec * df / 2.0)).astype(np.float32)
            y *= amp
            c = np.zeros((len(zl), n // 2 + 1), dtype=np.complex64)
            c[:, 1 : n // 2] = y
            del y, e, amp, spec
            out.append(sp_fft.irfft(c, n=n, axis=1, workers=-1).astype(np.float32))
            del c
        return out[0], out[1]

    @property
    def nbytes(self) -> int:
        """Memory held by the turbulence grids, bytes."""
        return sum(g.nbytes for g in (self._u, self._w) if g is not None)

    # --- events ----------------------------------------------------------------------------
    def _prepare_events(self) -> list[tuple[str, float, float, float, str]]:
        turb = self.config.turbulence
        out = []
        for ev in self.config.events:
            mag = ev.magnitude
            if ev.kind == "eog" and mag is None:
                if self.sigma_u <= 0.0:
                    raise ValueError(
                        "WindEvent eog: magnitude = None needs turbulence "
                        "(TurbulenceConfig.intensity > 0) for sigma_1; give magnitude in m/s"
                    )
                mag = eog_iec(self.v_hub, self.sigma_u, ev.v_ref_m_s, ev.diameter_m,
                              float(iec_lambda1(turb.z_hub_m, 3)))
            if ev.kind in ("slope", "direction"):
                mag = math.radians(float(mag))
            out.append((ev.kind, ev.t_start_s, ev.duration_s, float(mag), ev.component))
        return out

    def event_amplitudes(self) -> list[float]:
        """Amplitude of each event in effect (m/s, or rad for slope/direction)."""
        return [e[3] for e in self._events]

    def _event_terms(self, t: float) -> tuple[float, float, float, float]:
        """(dU along m/s, dW normal m/s, slope rad, direction rad) at time ``t`` (s)."""
        du = dw = 0.0
        slope = self._slope0
        theta = 0.0
        for kind, t0, T, A, comp in self._events:
            tau = t - t0
            if tau <= 0.0:
                continue
            if kind in ("ramp", "slope", "direction"):
                frac = min(tau / T, 1.0)
                if kind == "ramp":
                    du += A * frac
                elif kind == "slope":
                    slope += A * frac
                else:
                    theta += 0.5 * A * (1.0 - math.cos(math.pi * frac))
                continue
            if tau >= T:
                continue
            if kind == "eog":
                du += -0.37 * A * math.sin(3 * math.pi * tau / T) * (
                    1.0 - math.cos(2 * math.pi * tau / T))
            else:
                g = 0.5 * A * (1.0 - math.cos(2 * math.pi * tau / T))
                if comp == "along":
                    du += g
                else:
                    dw += g
        return du, dw, slope, theta

    # --- sampling --------------------------------------------------------------------------
    def turbulence(self, x: np.ndarray, z: np.ndarray, t: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
        """Turbulent parts ``(u', w')`` (m/s) at points ``x, z`` (m), times ``t`` (s); broadcast."""
        x, z, t = np.broadcast_arrays(np.asarray(x, float), np.asarray(z, float),
                                      np.asarray(t, float))
        if self._u is None:
            return np.zeros(x.shape), np.zeros(x.shape)
        q = (x - self.v_hub * t - self.xi0) / self.dxi
        q0 = np.floor(q)
        fq = q - q0
        i0 = np.mod(q0.astype(np.int64), self.n_xi)
        i1 = np.mod(i0 + 1, self.n_xi)
        r = np.clip(z, 0.0, self._zmax) / self.dz
        r0 = np.minimum(np.floor(r).astype(np.int64), self._nz - 2)
        fr = r - r0
        res = []
        for g in (self._u, self._w):
            lo = g[r0, i0] * (1 - fq) + g[r0, i1] * fq
            hi = g[r0 + 1, i0] * (1 - fq) + g[r0 + 1, i1] * fq
            res.append((lo * (1 - fr) + hi * fr).astype(float))
        return res[0], res[1]

    def sample(self, x: np.ndarray, z: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Wind ``[v_wx, v_wz]`` (m/s) at ``x, z`` (m), ``t`` (s); broadcast, shape (..., 2)."""
        x, z, t = np.broadcast_arrays(np.asarray(x, float), np.asarray(z, float),
                                      np.asarray(t, float))
        up, wp = self.turbulence(x, z, t)
        mean = np.asarray(self.config.profile.speed(z), dtype=float)
        flat_t = t.reshape(-1)
        terms = np.array([self._event_terms(float(tt)) for tt in flat_t]).reshape(
            (*t.shape, 4)) if flat_t.size else np.zeros((*t.shape, 4))
        along = mean + terms[..., 0] + up
        normal = terms[..., 1] + wp
        ca_, sa = np.cos(terms[..., 2]), np.sin(terms[..., 2])
        vx = (along * ca_ - normal * sa) * np.cos(terms[..., 3])
        vz = along * sa + normal * ca_
        return np.stack([vx, vz], axis=-1)

    def sample_point(self, x: float, z: float, t: float) -> tuple[float, float]:
        """Wind ``(v_wx, v_wz)`` (m/s) at one point ``(x, z)`` (m) and time ``t`` (s).

        Same values as ``sample`` (to float32 rounding of the grids), without NumPy
        overhead: the closed loop calls it once per plant step.
        """
        up = wp = 0.0
        if self._has_turb:
            q = (x - self.v_hub * t - self.xi0) / self.dxi
            q0 = math.floor(q)
            fq = q - q0
            gq = 1 - fq
            n_xi = self.n_xi
            i0 = q0 % n_xi
            i1 = (i0 + 1) % n_xi
            r = (z if 0.0 <= z <= self._zmax else min(max(z, 0.0), self._zmax)) / self.dz
            r0 = min(int(r), self._nz - 2)
            r1 = r0 + 1
            fr = r - r0
            gr = 1 - fr
            u, w = self._mv  # type: ignore[misc]
            up = ((u[r0, i0] * gq + u[r0, i1] * fq) * gr
                  + (u[r1, i0] * gq + u[r1, i1] * fq) * fr)
            wp = ((w[r0, i0] * gq + w[r0, i1] * fq) * gr
                  + (w[r1, i0] * gq + w[r1, i1] * fq) * fr)
        mean = self._uniform if self._uniform is not None else float(
            self.config.profile.speed(z))
        if not self._events:  # constant slope, no direction change
            c, s = self._cos_sin0
            along = mean + 0.0 + up
            normal = 0.0 + wp
            return along * c - normal * s, along * s + normal * c
        du, dw, slope, theta = self._event_terms(t)
        along = mean + du + up
        normal = dw + wp
        c, s = math.cos(slope), math.sin(slope)
        vx = (along * c - normal * s) * (math.cos(theta) if theta else 1.0)
        return vx, along * s + normal * c

    def __call__(self, x: np.ndarray, z: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Alias of ``sample``."""
        return self.sample(x, z, t)


def realized_statistics(v_along: np.ndarray, v_vert: np.ndarray, dt: float) -> dict[str, object]:
    """Statistics of a wind record at one point.

    Parameters
    ----------
    v_along, v_vert
        Along-wind and vertical components, m/s, sampled every ``dt`` s.

    Returns
    -------
    dict
        ``mean_m_s`` and ``std_m_s`` ([along, vertical], m/s), ``turbulence_intensity``
        ([along, vertical] std over the mean along speed), ``integral_length_m``
        ([along, vertical]: mean speed times the integral time scale, the integral of
        the autocorrelation up to its first zero crossing), m. The estimate is noisy and,
        for records shorter than a few hundred integral time scales, biased low (removing
        the record's mean pulls the first zero crossing in).
    """
    means, stds, lengths = [], [], []
    u_mean = float(np.mean(v_along))
    for v in (np.asarray(v_along, float), np.asarray(v_vert, float)):
        m = float(np.mean(v))
        d = v - m
        s = float(np.std(d))
        means.append(m)
        stds.append(s)
        if s == 0.0:
            lengths.append(0.0)
            continue
        n = len(d)
        nfft = sp_fft.next_fast_len(2 * n)
        spec = sp_fft.rfft(d, nfft)
        acf = sp_fft.irfft(spec * np.conj(spec), nfft)[:n] / (np.arange(n, 0, -1))
        acf = acf / acf[0]
        neg = np.nonzero(acf <= 0.0)[0]
        stop = int(neg[0]) if neg.size else n
        lengths.append(float(np.trapezoid(acf[:stop], dx=dt)) * abs(u_mean))
    ti = [s / abs(u_mean) if u_mean != 0 else math.inf for s in stds]
    return {"mean_m_s": means, "std_m_s": stds, "turbulence_intensity": ti,
            "integral_length_m": lengths}
