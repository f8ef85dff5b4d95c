"""A run directory: one campaign on one rig, recorded as one or more parts (a resume adds a part).

    runs/zero_wind_sweep-20261212-191500/
        run.json                    what was run: the campaign and rig files, resolved, and the parts
        part-001.mcap               the recording of the first part
        part-001.manifest.json      its finished steps and exit status
        part-002.mcap ...           after `rig resume`
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

from rig.config import CampaignConfig, ConfigError, RigConfig, parse_campaign, parse_rig

RUN_FILE = "run.json"


class RunDirError(RuntimeError):
    pass


@dataclass
class RunDir:
    path: Path
    campaign: CampaignConfig
    rig: RigConfig
    parts: list[str]

    @classmethod
    def create(cls, out_dir: Path, campaign: CampaignConfig, rig: RigConfig, stamp: str | None = None) -> "RunDir":
        out_dir = Path(out_dir)
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RunDirError(f"cannot create the output directory {out_dir}: {exc.strerror}; "
                              "choose another with --out") from None
        if not os.access(out_dir, os.W_OK):
            raise RunDirError(f"the output directory {out_dir} is not writable; choose another with --out")
        stamp = stamp or time.strftime("%Y%m%d-%H%M%S")
        base = out_dir / f"{campaign.name}-{stamp}"
        path = base
        n = 1
        while path.exists():
            n += 1
            path = Path(f"{base}-{n}")
        path.mkdir()
        rd = cls(path, campaign, rig, [])
        rd.save()
        return rd

    @classmethod
    def load(cls, path: Path) -> "RunDir":
        path = Path(path)
        f = path / RUN_FILE
        try:
            data = json.loads(f.read_text())
        except OSError:
            raise RunDirError(f"{path} is not a run directory: {RUN_FILE} is missing") from None
        except json.JSONDecodeError as exc:
            raise RunDirError(f"{f} is corrupt ({exc}); it cannot be resumed") from None
        try:
            camp = parse_campaign(data["campaign"], f"{f}: campaign")
            rig = parse_rig(data["rig"], f"{f}: rig")
        except (KeyError, ConfigError) as exc:
            raise RunDirError(f"{f} does not describe a run: {exc}") from None
        return cls(path, camp, rig, list(data.get("parts", [])))

    def save(self) -> None:
        data = {"campaign": self.campaign.model_dump(mode="json"), "rig": self.rig.model_dump(mode="json"),
                "parts": self.parts}
        tmp = self.path / (RUN_FILE + ".tmp")
        tmp.write_text(json.dumps(data, indent=2))
        os.replace(tmp, self.path / RUN_FILE)

    def new_part(self) -> Path:
        name = f"part-{len(self.parts) + 1:03d}.mcap"
        self.parts.append(name)
        self.save()
        return self.path / name

    def finished_indices(self) -> set[int]:
        """Step indices finished in any part (from the manifests; a crashed part's manifest counts too)."""
        from rig.recorder import RunManifest, manifest_path_for

        done: set[int] = set()
        for part in self.parts:
            mpath = manifest_path_for(self.path / part)
            if mpath.exists():
                done |= RunManifest.load(mpath).finished_indices
        return done
