"""The terminal's digest of the vehicles' notices (gcs.digest): one line per event of many."""

from __future__ import annotations

from collections import Counter

from hypothesis import given
from hypothesis import strategies as st

from gcs.digest import HOLD_S, INFO_HOLD_S, JOIN_S, Digest, Line, vehicles
from gcs.vehicle import Notice


def test_ranges_of_system_ids() -> None:
    assert vehicles([3]) == "vehicle 3"
    assert vehicles([4, 2, 1, 3]) == "vehicles 1-4"
    assert vehicles([1, 2, 3, 5, 7, 8, 8]) == "vehicles 1-3, 5, 7-8"


def test_a_notice_from_every_vehicle_is_one_line_shared_with_its_companions() -> None:
    digest = Digest(3)
    for sysid, t in ((2, 0.0), (1, 0.1), (3, 0.2)):
        digest.add(Notice(sysid, "info", "says 'Armed by external command'"), t)
        digest.add(Notice(sysid, "info", "OFFBOARD, armed"), t + 0.05)
    assert digest.due(0.2 + JOIN_S - 0.01) == []
    assert digest.due(0.2 + JOIN_S) == [  # the second group completed 0.05 s later: it joins
        Line("info", "vehicles 1-3: says 'Armed by external command'; OFFBOARD, armed")
    ]
    assert digest.flush() == []


def test_warnings_are_told_within_their_hold_news_by_the_next_step() -> None:
    digest = Digest(4)
    digest.add(Notice(1, "warning", "ARM refused: DENIED"), 0.0)
    digest.add(Notice(3, "warning", "ARM refused: DENIED"), 0.6)
    digest.add(Notice(2, "info", "says 'Landing detected'"), 0.5)
    assert digest.due(HOLD_S - 0.01) == []
    assert digest.due(HOLD_S) == [Line("warning", "vehicles 1, 3: ARM refused: DENIED")]
    assert digest.due(INFO_HOLD_S - 0.01) == []
    digest.add(Notice(4, "info", "says 'Landing detected'"), 20.0)
    assert digest.flush() == [Line("info", "vehicles 2, 4: says 'Landing detected'")]
    digest.add(Notice(1, "info", "link back"), 0.0)
    assert digest.due(INFO_HOLD_S) == [Line("info", "vehicle 1: link back")]


def test_levels_are_not_merged_and_details_are_not_told() -> None:
    digest = Digest(2)
    digest.add(Notice(1, "error", "link lost"), 0.0)
    digest.add(Notice(2, "info", "link lost"), 0.0)
    digest.add(Notice(1, "detail", "local origin from HOME_POSITION: 47, 8"), 0.0)
    assert digest.flush() == [
        Line("error", "vehicle 1: link lost"),
        Line("info", "vehicle 2: link lost"),
    ]


@given(
    st.lists(
        st.tuples(st.integers(1, 8), st.sampled_from(["a", "b", "c"]), st.floats(0, 20.0)),
        max_size=60,
    )
)
def test_every_notice_is_told_and_none_more_often_than_it_came(
    notices: list[tuple[int, str, float]],
) -> None:
    """Nothing is lost, whatever the order and timing: each (vehicle, text) noticed is in some
    line, and in no more lines than times it came (a repeat within a hold is told once)."""
    digest = Digest(8)
    lines: list[Line] = []
    now = 0.0
    for sysid, text, dt in notices:
        now += dt
        digest.add(Notice(sysid, "info", text), now)
        lines += digest.due(now)
    lines += digest.flush()
    told: Counter[tuple[int, str]] = Counter()
    for line in lines:
        who, texts = line.text.split(": ", 1)
        for part in who.removeprefix("vehicles ").removeprefix("vehicle ").split(", "):
            lo, _, hi = part.partition("-")
            for text in texts.split("; "):
                told.update((s, text) for s in range(int(lo), int(hi or lo) + 1))
    came = Counter((s, t) for s, t, _ in notices)
    assert told.keys() == came.keys()
    assert all(told[k] <= came[k] for k in came), (told, came)
