"""Amend a tuned gain file by hand (scripts/set_inner_gain.py, scripts/set_end_stop.py): the
amended gains re-scored exactly as `afsmc tune` scores its result (studies.tuning.problem.score_arm,
the training objective with its margin, the validation one without), and the change recorded in
the file's provenance (`amendments`). The tuner's own record (command, parameters, its scores)
stays as it was, under the amendment's `before`; `cost`, `cost_validation` and the tuned arm's
`scores` become the amended file's."""

from __future__ import annotations

import datetime
from pathlib import Path

from afsmc_common import code_version
from firmware_model.config import ControllerConfig
from firmware_model.gains import GainSet, save_gains
from plant.params import VehicleParams
from studies.tuning.problem import RoadSet, get_protocol, score_arm


def amend_gain_file(path: Path, original: GainSet, amended: GainSet, controller: str, *, change: str, why: str,
                    command: str) -> tuple[dict, dict]:
    """Score `amended` on the protocol `original` was tuned on, save it at `path` with the
    amendment recorded; returns (scores {"training", "validation"}, the amendment record)."""
    prov = dict(original.provenance)
    label = f"tuned ({controller})"
    proto = get_protocol(prov["protocol"])
    vehicle, config = VehicleParams(), ControllerConfig()
    scores = {"training": score_arm(RoadSet(proto.training, vehicle, config), controller, amended, proto.objective),
              "validation": score_arm(RoadSet(proto.validation, vehicle, config), controller, amended,
                                      proto.report_objective)}
    record = {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "change": change,
        "why": why,
        "command": command,
        "code_version": code_version(),
        "before": {"cost": prov.get("cost"), "cost_validation": prov.get("cost_validation"),
                   "scores": prov["scores"].get(label)},
    }
    prov["scores"] = {**prov["scores"], label: scores}
    prov["cost"] = scores["training"]["cost"]
    prov["cost_validation"] = scores["validation"]["cost"]
    prov["amendments"] = list(prov.get("amendments", [])) + [record]
    save_gains(GainSet(amended.controller, amended.corners, prov, amended.inner, amended.equivalent), path)
    return scores, record
