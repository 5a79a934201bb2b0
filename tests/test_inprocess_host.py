"""The in-process host's two ways in (orchestrator/hosting/host.py): ``step_all``, which the master's
loop calls while no agent has failed, and ``exchange``, which wraps it: the same bits from real
agents, the same AgentFailure (with the replies of the agents stepped before) for an agent that
raises or commands a non-finite value, and nothing stepped for a killed agent."""

from __future__ import annotations

import pytest

from agents.messages import AgentEvent, Command, Measurement, StepReply, StepRequest
from orchestrator.hosting.host import AgentFailure, InProcessHost
from tests.test_distributed import case2, requests_for
from tests.test_transport import same_bits


def _fields(requests: dict[str, StepRequest]):
    k = next(iter(requests.values())).k
    t = next(iter(requests.values())).t
    measurements = {n: tuple(r.measurement) for n, r in requests.items()}
    inboxes = {n: r.inbox for n, r in requests.items() if r.inbox}
    events = {n: r.events for n, r in requests.items() if r.events}
    return k, t, measurements, inboxes, events, list(requests)


def test_step_all_gives_the_replies_of_exchange_bit_for_bit_with_real_agents():
    sc = case2(2.0)
    configs = sc.agent_configs()
    with InProcessHost() as ref, InProcessHost() as host:
        ref.start(configs)
        host.start(configs)
        last: dict[str, StepReply] = {}
        sent = 0
        for k in range(150):
            requests = requests_for(sc, k, last)
            if k == 40:  # an event on the way in, as the schedule hands one
                event = AgentEvent("set_parameter", {"key": "consensus.k_ij", "value": 0.7})
                requests["F1"] = requests["F1"]._replace(events=(event,))
            last = ref.exchange(requests)
            commands, diagnostics, outboxes = host.step_all(*_fields(requests))
            outboxes = dict(outboxes)
            got = {n: StepReply(k, commands[n], outboxes.get(n, ()), diagnostics[n]) for n in requests}
            assert same_bits(got, last), f"step {k}"
            assert list(commands) == list(requests)  # in the vehicles' order
            sent += len(outboxes)
    assert sent > 0  # messages did flow


class Probe:
    """An agent that counts its steps, raises at ``fail_at`` and commands inf at ``inf_at``."""

    diagnostic_names = ("k",)

    def __init__(self, fail_at: int = -1, inf_at: int = -1) -> None:
        self.fail_at, self.inf_at, self.steps = fail_at, inf_at, 0

    def step(self, k, t, measurement, inbox):
        self.steps += 1
        if k == self.fail_at:
            raise RuntimeError(f"probe failure at step {k}")
        return Command(float("inf") if k == self.inf_at else 1.0, 0.0, 0.0), []

    def diagnostics(self):
        return (float(self.steps),)


def _host(**probes) -> InProcessHost:
    host = InProcessHost()
    for name, probe in probes.items():
        host.add_agent(name, probe)
    return host


def _step(host: InProcessHost, k: int, names):
    return host.step_all(k, k * 0.01, dict.fromkeys(names, tuple(range(10))), {}, {}, names)


FAULTS = [
    ("fail_at", "RuntimeError: probe failure at step 2"),
    ("inf_at", "its agent sent a non-finite command (inf, 0.0, 0.0) (step 2)"),
]


@pytest.mark.parametrize(("fault", "reason"), FAULTS)
def test_a_failing_agent_is_the_same_agent_failure_either_way(fault, reason):
    names = ["L", "F1", "F2"]
    raised = {}
    for way in ("step_all", "exchange"):
        host = _host(L=Probe(), F1=Probe(**{fault: 2}), F2=Probe())
        for k in range(2):
            _step(host, k, names)
        with pytest.raises(AgentFailure) as info:
            if way == "step_all":
                _step(host, 2, names)
            else:
                host.exchange({n: StepRequest(2, 0.02, Measurement(*range(10))) for n in names})
        raised[way] = info.value
        assert host._agents["F2"].steps == 2  # the agents after the failing one not stepped
    a, b = raised["step_all"], raised["exchange"]
    assert (a.vehicle, a.k, a.reason) == (b.vehicle, b.k, b.reason) == ("F1", 2, reason)
    assert same_bits(a.replies, b.replies) and list(a.replies) == ["L"]


def test_a_killed_agent_is_left_to_exchange_with_nothing_stepped():
    probes = {"L": Probe(), "F1": Probe()}
    host = _host(**probes)
    _step(host, 0, ["L", "F1"])
    host.kill("F1")
    assert _step(host, 1, ["L", "F1"]) is None
    assert [p.steps for p in probes.values()] == [1, 1]
    assert _step(host, 1, ["L", "nobody"]) is None  # an unknown agent too
    with pytest.raises(AgentFailure, match="killed"):
        host.exchange({n: StepRequest(1, 0.01, Measurement(*range(10))) for n in ("L", "F1")})
