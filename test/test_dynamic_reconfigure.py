"""The live-tuning configs (cfg/*.cfg) against the configs they tune: the same names, the same
defaults as the dataclasses and config/guide.yaml, ranges the validation accepts."""
import dataclasses
import pathlib

import pytest
import yaml

from freehand_us_guide.cfg import AnalysisConfig as AnalysisTuning, SessionConfig as SessionTuning
from freehand_us_guide.image_analysis import AnalysisConfig
from freehand_us_guide.ros.calculation_node import TUNABLE
from freehand_us_guide.session import SessionConfig

GUIDE = yaml.safe_load((pathlib.Path(__file__).resolve().parents[1] / "config" / "guide.yaml").read_text())
CASES = [("analysis", AnalysisTuning, AnalysisConfig), ("session", SessionTuning, SessionConfig)]


@pytest.mark.parametrize("section, tuning, config", CASES)
def test_names_and_defaults_agree(section, tuning, config):
    assert set(tuning.defaults) - {"groups"} == set(TUNABLE[section])
    for name in TUNABLE[section]:
        assert tuning.defaults[name] == getattr(config(), name), name
        assert tuning.defaults[name] == GUIDE[section].get(name, getattr(config(), name)), name


@pytest.mark.parametrize("section, tuning, config", CASES)
def test_each_range_end_is_valid_alone_or_refused_by_an_order(section, tuning, config):
    """Every end of a cfg range passes validate() with the rest at its defaults, but for those
    bound by another parameter (shadow_level ≥ signal_level ≥ …), whose refusal the node reports."""
    ordered = {("signal_level", "max"), ("shadow_level", "min"), ("shadow_rest", "min")}
    for name in TUNABLE[section]:
        for which, end in (("min", tuning.min[name]), ("max", tuning.max[name])):
            candidate = dataclasses.replace(config(), **{name: type(getattr(config(), name))(end)})
            if (name, which) in ordered:
                with pytest.raises(ValueError):
                    candidate.validate()
            else:
                candidate.validate()
