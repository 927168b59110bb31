"""``mapdiag demo --pairs``: a pair naming a session the data does not hold is refused by name
(it was dropped without a word: ``--pairs 2012-01-22:2099-01-01`` ran no pair at all)."""

from __future__ import annotations

import pytest

from diagnosis.demo import _pairs, demo_config
from toolkit.core.errors import ConfigError

SESSIONS = ["2012-01-22", "2012-03-31", "2012-08-04", "2012-11-17"]


def test_known_pairs_are_kept_in_order() -> None:
    config = demo_config("quick", pairs=("2012-08-04:2012-11-17", "2012-01-22:2012-03-31"))
    assert _pairs(config, SESSIONS) == [
        ("2012-08-04", "2012-11-17"),
        ("2012-01-22", "2012-03-31"),
    ]


@pytest.mark.parametrize("spec", ["2012-01-22:2099-01-01", "1999-01-01:2012-03-31"])
def test_a_pair_of_an_unknown_session_is_refused_listing_the_sessions(spec: str) -> None:
    config = demo_config("quick", pairs=("2012-01-22:2012-03-31", spec))
    with pytest.raises(ConfigError) as caught:
        _pairs(config, SESSIONS)
    message = str(caught.value)
    assert len(message.splitlines()) == 1
    assert spec in message and ", ".join(SESSIONS) in message
    missing = next(s for s in spec.split(":") if s not in SESSIONS)
    assert repr(missing) in message


def test_a_pair_of_one_session_is_refused() -> None:
    config = demo_config("quick", pairs=("2012-03-31:2012-03-31",))
    with pytest.raises(ConfigError, match="one session"):
        _pairs(config, SESSIONS)
