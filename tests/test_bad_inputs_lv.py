"""Bad inputs of the two-season Lotka-Volterra case (cases/lotka_volterra/seasons_1.yaml):
asking for a season start the optimal policy does not have, or a switch that does not exist.
One line naming the YAML path and the value, exit 2, and no ETT file left."""

import pytest
import yaml

from cli_harness import assert_bad_input
from conftest import CASES

LV = CASES / "lotka_volterra"


def seasons_with(event: dict) -> dict:
    """seasons_1.yaml with another ``event`` (the weights path made absolute)."""
    data = yaml.safe_load((LV / "seasons_1.yaml").read_text())
    data["networks"]["N"]["weights"] = str(LV / "weights" / "lv_net.h5")
    data["event"] = event
    return data


ROWS = [  # (event, exit code, words)
    # season 3 would start at the 5th switch: the optimum has 3 switches before t_f
    ({"switch": "u", "occurrence": 5}, 2, ["event", "switches only 3 time(s)", "not 5", "event.occurrence"]),
    ({"switch": "u", "occurrence": 0}, 2, ["event.occurrence", "0", "greater than or equal to 1"]),
    ({"switch": "hunting", "occurrence": 1}, 2, ["event.switch", "'hunting'", "u"]),
]


@pytest.mark.parametrize("event,code,words", ROWS, ids=[str(r[0]) for r in ROWS])
def test_bad_season_events(tmp_path, event, code, words):
    case = tmp_path / "case.yaml"
    case.write_text(yaml.safe_dump(seasons_with(event)))
    out = tmp_path / "ett.h5"
    assert_bad_input(["expand", case, "-o", out, "-q"], code, words, [out])
