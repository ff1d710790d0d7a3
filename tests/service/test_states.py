import pytest

from companion.service.states import IllegalTransition, ServiceState, StateMachine

S = ServiceState


def make() -> StateMachine:
    t = iter(range(1000))
    return StateMachine(clock_s=lambda: float(next(t)))


def test_nominal_flight_sequence_is_allowed_and_logged() -> None:
    sm = make()
    seen: list[str] = []
    sm.listeners.append(lambda tr: seen.append(f"{tr.source}->{tr.target}"))
    for target in (
        S.IDLE,
        S.PLANNING,
        S.UPLOADING,
        S.TAKEOFF,
        S.MISSION,
        S.AVOIDING,
        S.RESUMING,
        S.MISSION,
        S.LANDING,
        S.DONE,
    ):
        sm.to(target, "test")
    assert sm.state == S.DONE
    assert len(sm.history) == 10
    assert seen[0] == "connecting->idle" and seen[-1] == "landing->done"
    assert [h.t_s for h in sm.history] == sorted(h.t_s for h in sm.history)


def test_illegal_transition_raises() -> None:
    sm = make()
    with pytest.raises(IllegalTransition):
        sm.to(S.MISSION, "skip everything")
    sm.to(S.IDLE, "hb")
    with pytest.raises(IllegalTransition):
        sm.to(S.IDLE, "same state")


@pytest.mark.parametrize("state", list(ServiceState))
def test_hold_is_reachable_from_everywhere(state: ServiceState) -> None:
    sm = make()
    sm.state = state
    if state == S.HOLD:
        with pytest.raises(IllegalTransition):
            sm.to(S.HOLD, "again")
    else:
        sm.to(S.HOLD, "failsafe")
        assert sm.state == S.HOLD
