"""Which agent factories an agent process may use, and the check of the config answer it receives.

An agent process builds its agents only through factories it knows itself: the project's own
(:data:`DEFAULT_FACTORY`), those named with ``--factory module:function`` on its own command line,
and those installed as Python entry points of the group :data:`ENTRY_POINT_GROUP`. The factory in
the orchestrator's config answer is a *name* looked up among them; a name the process does not know
is refused, naming it and the known ones, and nothing is imported for it. The config itself is data
(JSON), checked here for its shape and by the factory (``agents.agent.make_agent`` validates it
like a scenario table).
"""

from __future__ import annotations

import importlib
import json
import math
from collections.abc import Callable, Sequence
from typing import Any

DEFAULT_FACTORY = "agents.agent:make_agent"
ENTRY_POINT_GROUP = "auv_cosim.agent_factories"
MAX_CONFIG_BYTES = 4 * 1024 * 1024
"""The largest config answer an agent process decodes [bytes] (a vehicle's config is a few kB)."""

_BODY_KEYS = {"vehicle", "config", "factory", "step_timeout_s", "step_in_receiver"}


def check_factory_spec(spec: str) -> str:
    """``module:function`` with both parts dotted Python identifiers; returns it."""
    module, _, attr = spec.partition(":")
    parts = module.split(".") + attr.split(".")
    if not module or not attr or not all(p.isidentifier() for p in parts):
        raise ValueError(
            f"agent factory {spec!r} is not valid (valid: 'module:function', e.g. {DEFAULT_FACTORY})"
        )
    return spec


class FactoryRegistry:
    """The factories one agent process knows: name -> ``module:function``."""

    def __init__(self, extra: Sequence[str] = (), *, use_entry_points: bool = True) -> None:
        self.specs: dict[str, str] = {DEFAULT_FACTORY: DEFAULT_FACTORY}
        for spec in extra:
            self.specs[check_factory_spec(spec)] = spec
        if use_entry_points:
            from importlib.metadata import entry_points  # heavy (20-50 ms): only in an agent process

            for ep in entry_points(group=ENTRY_POINT_GROUP):
                self.specs.setdefault(ep.name, ep.value)
                self.specs.setdefault(ep.value, ep.value)

    def known(self) -> list[str]:
        return sorted(self.specs)

    def resolve(self, name: Any) -> Callable[[dict], Any]:
        """The factory called ``name``; ValueError naming it and the known ones if it is not known."""
        spec = self.specs.get(name) if isinstance(name, str) else None
        if spec is None:
            raise ValueError(
                f"agent factory {name!r} is not known to this agent process, refused (known: "
                f"{', '.join(self.known())}); an agent process builds agents only through the "
                f"project's factory, one named with --factory on its own command line or one installed "
                f"as a {ENTRY_POINT_GROUP!r} entry point"
            )
        module, _, attr = spec.partition(":")
        obj: Any = importlib.import_module(module)
        for part in attr.split("."):
            obj = getattr(obj, part)
        if not callable(obj):
            raise ValueError(f"agent factory {name!r} ({spec}) is not callable")
        return obj


def _finite_json(value: Any, where: str) -> None:
    """Only JSON data, and no NaN or infinity (Python's json accepts them)."""
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{where} = {value!r} is not a finite number")
    if isinstance(value, dict):
        for key, item in value.items():
            _finite_json(item, f"{where}.{key}")
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _finite_json(item, f"{where}[{i}]")


def parse_config_answer(payload: bytes, vehicle: str) -> dict:
    """The orchestrator's config answer for ``vehicle``, checked: a JSON object with the keys
    vehicle (= ``vehicle``), config (an object), factory (a string), step_timeout_s (a number > 0),
    step_in_receiver (a boolean). ValueError naming what is wrong."""
    where = f"agent {vehicle}: the config answer"
    if len(payload) > MAX_CONFIG_BYTES:
        raise ValueError(f"{where} is {len(payload)} bytes (at most {MAX_CONFIG_BYTES})")
    try:
        body = json.loads(payload)
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:  # deep nesting: RecursionError
        raise ValueError(f"{where} is not JSON: {exc}") from None
    if not isinstance(body, dict):
        raise ValueError(f"{where} is not a JSON object: {type(body).__name__}")
    unknown = sorted(set(body) - _BODY_KEYS)
    missing = sorted({"vehicle", "config", "factory"} - set(body))
    if unknown or missing:
        raise ValueError(
            f"{where} has unknown keys {unknown} / lacks {missing} (valid: {', '.join(sorted(_BODY_KEYS))})"
        )
    if body["vehicle"] != vehicle:
        raise ValueError(f"{where}: key 'vehicle' = {body['vehicle']!r}, expected {vehicle!r}")
    if not isinstance(body["config"], dict):
        raise ValueError(f"{where}: key 'config' must be an object, got {type(body['config']).__name__}")
    _finite_json(body["config"], f"{where}: config")
    if not isinstance(body["factory"], str):
        raise ValueError(f"{where}: key 'factory' = {body['factory']!r} must be a string")
    timeout = body.get("step_timeout_s", 5.0)
    if isinstance(timeout, bool) or not isinstance(timeout, int | float) or not timeout > 0:
        raise ValueError(f"{where}: key 'step_timeout_s' = {timeout!r} must be a number > 0")
    if not isinstance(body.get("step_in_receiver", True), bool):
        raise ValueError(
            f"{where}: key 'step_in_receiver' = {body['step_in_receiver']!r} must be true or false"
        )
    return body
