"""``mamtp experiment`` says how long it will take in a unit a person reads: the smoke profile's
few seconds are "under 1 core-minute", never "0 core-minutes"."""

from __future__ import annotations

from pathlib import Path

import pytest

from mamtp.experiments.run import FIGURES, PROFILES, _announce, duration, estimate, pending, plan


@pytest.mark.parametrize(("seconds", "kind", "text"), [
    (0.0, "core-", "under 1 core-minute"),
    (29.0, "core-", "under 1 core-minute"),
    (59.9, "", "under 1 minute"),
    (60.0, "", "1 minute"),
    (89.0, "core-", "1 core-minute"),
    (91.0, "core-", "2 core-minutes"),
    (3599.0, "", "60 minutes"),
    (3600.0, "core-", "1.0 core-hours"),
    (6 * 3600 + 180, "", "6.0 hours"),
])
def test_duration_by_hand(seconds, kind, text):
    assert duration(seconds, kind) == text


def test_the_smoke_profile_announces_under_a_core_minute_not_zero(tmp_path, capsys):
    sweeps, _ = plan([FIGURES["fig10"]], PROFILES["smoke"], None)
    todo = pending(sweeps, Path(tmp_path))
    assert 0 < estimate(todo) < 60  # the smoke profile: seconds of work
    _announce([FIGURES["fig10"]], PROFILES["smoke"], sweeps, todo, tmp_path, 2, None)
    err = capsys.readouterr().err
    assert "estimated under 1 core-minute, under 1 minute on 2 workers" in err
    assert " 0 core-minutes" not in err and " 0 minutes" not in err
    assert list(tmp_path.iterdir()) == []  # planning and announcing write nothing
