"""The tracking layer of one vehicle: kinematic controller (Eq. 18) + disturbance observer (FOSMO /
SMO / ESO) + velocity controller (FOTSMC / SMC / TSMC), built from a method configuration.

A method is data: ``agents/methods/<name>.toml`` with tables ``[kinematics]``, ``[observer]`` (with
``type``) and ``[controller]`` (with ``type``). A tracking config selects one and adjusts it:

    {"method": "fosmo-fotsmc",
     "overrides": {"controller": {"K1": [0.5, 5.5, 5.5]}, "kinematics": {"o": 0.1}},
     "nominal_model": {"M": 33.68, ...},            # Appendix A coefficients (default: Appendix A)
     "limits": {"tau_u": 150.0, "tau_q": 150.0, "tau_r": 150.0},   # N, N m
     "fractional_method": "soe",                   # "gl" | "l1" | "soe" (agents.fractional)
     "compensation": true}                         # false: Delta_hat = 0 in the control law

Order inside ``Tracker.step`` at t_k: the observer takes v_k and the command applied over
[t_{k-1}, t_k]; the kinematic layer gives U_d and its backward difference; the controller gives the
command held over [t_k, t_{k+1}].
"""

from __future__ import annotations

import copy
import json
import sys
import tomllib
from functools import cache
from importlib import resources

from agents import kernels, tracker_kernel
from agents.controllers import DEFAULT_LIMITS, VelocityController, make_controller
from agents.fractional import SoeBank
from agents.kinematics import KinematicController, KinematicGains
from agents.messages import COMMAND_NAMES, Command, Measurement, Reference
from agents.observers import Observer, default_operator_factory, make_nominal_model, make_observer

FRACTIONAL_METHODS: tuple[str, ...] = ("gl", "l1", "soe")
TRACKING_KEYS: tuple[str, ...] = (
    "method",
    "overrides",
    "nominal_model",
    "limits",
    "fractional_method",
    "compensation",
)
SECTIONS: tuple[str, ...] = ("kinematics", "observer", "controller")
_NO_DHAT: tuple[float, float, float] = (0.0, 0.0, 0.0)


def method_names() -> tuple[str, ...]:
    """Names of the shipped methods (agents/methods/*.toml)."""
    files = resources.files("agents").joinpath("methods").iterdir()
    return tuple(sorted(f.name[:-5] for f in files if f.name.endswith(".toml")))


@cache
def _load_method(name: str) -> dict:
    path = resources.files("agents").joinpath("methods", f"{name}.toml")
    with path.open("rb") as fh:
        try:
            data = tomllib.load(fh)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"agents/methods/{name}.toml: {exc}") from exc
    for section in SECTIONS:
        if not isinstance(data.get(section), dict):
            raise ValueError(f"agents/methods/{name}.toml: table [{section}] is missing")
    return data


def load_method(name: str, where: str = "tracking") -> dict:
    """A copy of the shipped method ``name`` (tables kinematics, observer, controller)."""
    names = method_names()
    if not isinstance(name, str) or name not in names:
        raise ValueError(
            f"{where}: key 'method' = {name!r} is not a shipped method; valid: {', '.join(names)}"
        )
    return copy.deepcopy(_load_method(name))


_VALIDATED: dict[str, dict] = {}
"""The resolved form of each tracking config that passed (by its canonical JSON): a run checks the
same config at its load, its agents' configs and their construction, each check building the
parts once (a few ms each)."""
_VALIDATED_MAX = 256


def validate_tracking_config(config: dict, where: str = "tracking") -> dict:
    """Check a tracking config; return the resolved form (method tables with overrides applied).

    Raises ValueError naming ``where``, the key, the bad value and what is valid. The resolved dict has
    keys method, kinematics, observer, controller, nominal_model, limits, fractional_method,
    compensation. A config with the same content as one that passed before is not checked again:
    its resolved form is copied (a config JSON cannot hold is always checked)."""
    try:
        key = json.dumps(config, sort_keys=True)
    except (TypeError, ValueError):  # not plain data (or keys of mixed types): no key, checked
        key = None
    resolved = _VALIDATED.get(key) if key is not None else None
    if resolved is None:
        resolved = _validate(config, where)
        if key is not None and len(_VALIDATED) < _VALIDATED_MAX:
            _VALIDATED[key] = copy.deepcopy(resolved)
        return resolved
    return copy.deepcopy(resolved)


def _validate(config: dict, where: str) -> dict:
    """validate_tracking_config's checks, every time."""
    if not isinstance(config, dict):
        raise ValueError(f"{where}: expected a table (dict), got {type(config).__name__}")
    unknown = sorted(set(config) - set(TRACKING_KEYS))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; valid keys: {', '.join(TRACKING_KEYS)}")
    if "method" not in config:
        raise ValueError(f"{where}: key 'method' is required; valid: {', '.join(method_names())}")
    method = load_method(config["method"], where)
    overrides = config.get("overrides", {}) or {}
    if not isinstance(overrides, dict):
        raise ValueError(f"{where}: key 'overrides' = {overrides!r} must be a table of {', '.join(SECTIONS)}")
    for section, table in overrides.items():
        if section not in SECTIONS:
            raise ValueError(f"{where}: key 'overrides.{section}' is not valid; valid: {', '.join(SECTIONS)}")
        if not isinstance(table, dict):
            raise ValueError(f"{where}: key 'overrides.{section}' = {table!r} must be a table")
        if "type" in table and table["type"] != method[section].get("type"):
            method[section] = {}  # a new observer/controller type starts from an empty parameter set
        method[section].update(copy.deepcopy(table))
    fractional_method = config.get("fractional_method", "soe")
    if fractional_method not in FRACTIONAL_METHODS:
        raise ValueError(
            f"{where}: key 'fractional_method' = {fractional_method!r} is not valid; "
            f"valid: {', '.join(FRACTIONAL_METHODS)}"
        )
    compensation = config.get("compensation", True)
    if not isinstance(compensation, bool):
        raise ValueError(
            f"{where}: key 'compensation' = {compensation!r} is not valid; valid: true "
            f"(the observer's Delta_hat enters the control law) or false (Delta_hat = 0)"
        )
    limits = dict(DEFAULT_LIMITS)
    user_limits = config.get("limits", {}) or {}
    if not isinstance(user_limits, dict):
        raise ValueError(
            f"{where}: key 'limits' = {user_limits!r} must be a table of {', '.join(COMMAND_NAMES)}"
        )
    for key, value in user_limits.items():
        if key not in COMMAND_NAMES:
            raise ValueError(f"{where}: key 'limits.{key}' is not valid; valid: {', '.join(COMMAND_NAMES)}")
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not (abs(value) <= sys.float_info.max and value > 0)
        ):
            raise ValueError(f"{where}: key 'limits.{key}' = {value!r} must be a positive number [N or N m]")
        limits[key] = float(value)
    resolved = {
        "method": config["method"],
        "kinematics": method["kinematics"],
        "observer": method["observer"],
        "controller": method["controller"],
        "nominal_model": dict(config.get("nominal_model", {}) or {}),
        "limits": limits,
        "fractional_method": fractional_method,
        "compensation": compensation,
    }
    _build(resolved, 0.01, where)  # every parameter is checked by constructing the parts once
    return resolved


_KINEMATIC_SWITCHES: tuple[str, ...] = ("sideslip_compensation",)


def _kinematic_gains(table: dict, where: str) -> KinematicGains:
    valid = KinematicGains.__dataclass_fields__
    values = {}
    for key, value in table.items():
        if key not in valid:
            raise ValueError(
                f"{where}.kinematics: unknown key '{key}' = {value!r}; valid keys: {', '.join(valid)}"
            )
        if key in _KINEMATIC_SWITCHES:
            if not isinstance(value, bool):
                raise ValueError(f"{where}.kinematics: key '{key}' = {value!r} must be true or false")
            values[key] = value
            continue
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not abs(value) <= sys.float_info.max
        ):
            raise ValueError(f"{where}.kinematics: key '{key}' = {value!r} is not a finite number")
        values[key] = float(value)
    gains = KinematicGains(**values)
    for key in ("k_x", "k_y", "k_z", "k_theta", "k_psi", "o", "rate_max", "sideslip_u_min"):
        if getattr(gains, key) <= 0.0:
            raise ValueError(f"{where}.kinematics: key '{key}' = {getattr(gains, key)!r} must be > 0")
    if gains.o_z < 0.0:
        raise ValueError(
            f"{where}.kinematics: key 'o_z' = {gains.o_z!r} must be >= 0 (0: the k_z term uses o)"
        )
    if gains.command_filter < 0.0:
        raise ValueError(
            f"{where}.kinematics: key 'command_filter' = {gains.command_filter!r} must be >= 0 "
            "[s] (0: no command filter)"
        )
    if not gains.u_d_min < gains.u_d_max:
        raise ValueError(
            f"{where}.kinematics: u_d_min = {gains.u_d_min!r} must be < u_d_max = {gains.u_d_max!r} [m/s]"
        )
    return gains


def _build(
    resolved: dict, h: float, where: str, bank=None
) -> tuple[KinematicController, Observer, VelocityController]:
    """The three parts; bank: an agents.fractional.SoeBank that builds their "soe" operators (the
    caller finalizes it), or None for standalone operators."""
    if not (isinstance(h, int | float) and h > 0.0):
        raise ValueError(f"{where}: step h = {h!r} must be > 0 [s]")
    model = make_nominal_model(resolved["nominal_model"], f"{where}.nominal_model")
    if bank is not None:
        method = resolved["fractional_method"]

        def factory(order: float, step: float):
            return bank.operator(order, step, method=method)
    else:
        factory = default_operator_factory(resolved["fractional_method"])
    kin = KinematicController(_kinematic_gains(resolved["kinematics"], where), h)
    obs_cfg = dict(resolved["observer"])
    obs = make_observer(
        obs_cfg.pop("type", None), obs_cfg, model, h, operator_factory=factory, where=f"{where}.observer"
    )
    ctl_cfg = dict(resolved["controller"])
    limits = tuple(resolved["limits"][k] for k in COMMAND_NAMES)
    ctl = make_controller(
        ctl_cfg.pop("type", None),
        ctl_cfg,
        model,
        h,
        limits,
        operator_factory=factory,
        where=f"{where}.controller",
    )
    return kin, obs, ctl


class Tracker:
    """Kinematics + observer + controller of one vehicle (stepwise, state reset by ``reset``).

    kernel: one of agents.kernels.KERNELS (None: $AUV_COSIM_AGENT_KERNEL, else "compiled");
    ``self.kernel`` says which one steps it. With the compiled kernel the parts ``kinematics``,
    ``observer`` and ``controller`` hold the configuration only: their state attributes are not
    advanced (build with kernel="reference" to read them step by step; ``diagnostics`` is the same
    with either)."""

    diagnostic_names: tuple[str, ...] = (
        "ud",
        "qd",
        "rd",
        "dhat_u",
        "dhat_q",
        "dhat_r",
        "x_e",
        "y_e",
        "z_e",
        "theta_e",
        "psi_e",
    )

    def __init__(self, resolved: dict, h: float, where: str = "tracking", kernel: str | None = None) -> None:
        kernel = kernels.resolve_kernel(kernel, where)
        self.config = resolved
        self.h = float(h)
        self.model = make_nominal_model(resolved["nominal_model"], f"{where}.nominal_model")
        self.compensation = bool(resolved.get("compensation", True))
        # the observer's and the controller's "soe" operators advance their far history together,
        # once per step (agents.fractional.SoeBank: fewer numpy calls, bit-identical results)
        bank = SoeBank()
        self.kinematics, self.observer, self.controller = _build(resolved, h, where, bank)
        bank.finalize()
        self._bank = bank if bank.size else None
        self._kernel = None
        if kernel == "compiled" and tracker_kernel.supported(
            self.observer, self.controller, resolved["fractional_method"]
        ):
            self._kernel = tracker_kernel.TrackerKernel(
                self.kinematics, self.observer, self.controller, self._bank, self.compensation
            )
            self.step = self._step_compiled
            self.diagnostics = self._kernel.diagnostics
        self.kernel = "compiled" if self._kernel is not None else "reference"
        self.compiled: tracker_kernel.TrackerKernel | None = self._kernel  # for a step fused with it
        self.reset()

    def reset(self) -> None:
        self.kinematics.reset()
        self.observer.reset()
        self.controller.reset()
        if self._bank is not None:
            self._bank.reset()
        if self._kernel is not None:
            self._kernel.reset()
        self._tau = (0.0, 0.0, 0.0)
        self._dhat = (0.0, 0.0, 0.0)

    def step(self, t: float, ref: Reference, measurement: Measurement) -> Command:
        """Command for [t_k, t_k + h] from the reference and the measurement at t_k [s]."""
        m = measurement
        u, v, w, q, r = m.u, m.v, m.w, m.q, m.r
        vel = (u, v, w, q, r)
        H = self.model.H(u, v, w, q, r)
        if self._bank is not None:
            self._bank.advance()  # before the observer and the controller push their samples
        dhat = self.observer.update(vel, self._tau, H)
        kin = self.kinematics
        U_d = kin.update(m, ref)
        # compensation off: the observer still runs (its estimate is recorded), the law gets Delta_hat = 0
        tau = self.controller.update(
            (u, q, r), U_d, (kin.ud_dot, kin.qd_dot, kin.rd_dot), H, dhat if self.compensation else _NO_DHAT
        )
        self._tau = tau
        self._dhat = dhat
        return Command(*tau)

    def _step_compiled(self, t: float, ref: Reference, measurement: Measurement) -> Command:
        """``step`` through the compiled kernel (the same results)."""
        return Command(*self._kernel.step(measurement, ref))

    def diagnostics(self) -> tuple[float, ...]:
        """Values in the order of ``diagnostic_names`` (after ``step``)."""
        k = self.kinematics
        d = self._dhat
        return (k.u_d, k.q_d, k.r_d, d[0], d[1], d[2], k.x_e, k.y_e, k.z_e, k.theta_e, k.psi_e)


def make_tracker(config: dict, h: float, where: str = "tracking", kernel: str | None = None) -> Tracker:
    """Validate ``config`` (see the module docstring) and build its Tracker for step h [s]
    (kernel: one of agents.kernels.KERNELS, None for the default)."""
    return Tracker(validate_tracking_config(config, where), h, where, kernel)
