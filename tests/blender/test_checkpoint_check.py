"""The add-on's Check button for the checkpoint (issue 11): the same report as `inspect-checkpoint`,
read in a child process, so torch never loads into Blender and a hostile file runs nothing."""

import hashlib
import os
from pathlib import Path

import torch


class _OsSystem:
    def __init__(self, command: str) -> None:
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


def test_check_button_reports_the_file_and_refuses_a_hostile_one(blender, params, session_dir):
    d = session_dir / "check-checkpoint"
    d.mkdir(exist_ok=True)
    marker = d / "PWNED"
    release = torch.load(params["checkpoint"], map_location="cpu", weights_only=True)
    torch.save({**release, "epoch": _OsSystem(f"touch {marker}")}, d / "hostile.pth.tar")
    torch.save({"epoch": 3, "optimizer_state_dict": {"state": {}, "param_groups": []}}, d / "no_weights.pth.tar")
    info = blender.run("check_checkpoint", **params, hostile=str(d / "hostile.pth.tar"),
                       no_weights=str(d / "no_weights.pth.tar"), marker=str(marker))
    assert info["disabled_without_checkpoint"] is True
    assert info["ok"] == ["FINISHED"]
    digest = hashlib.sha256(Path(params["checkpoint"]).read_bytes()).hexdigest()
    assert f"sha256      {digest}" in blender.last_output  # the CLI's report, in Blender's console
    assert "weights     under 'autoencoder_state_dict'" in blender.last_output
    assert "posix.system" in info["messages"]["hostile"]
    assert "'optimizer_state_dict' (dict" in info["messages"]["no_weights"]
    assert info["marker_exists"] is False and not marker.exists()
