"""The batch manifest (warpdeform.batch.manifest): TOML in, every key validated with one-line errors, each
shot checked by the bake command's own parser."""

from __future__ import annotations

import os

import pytest

from warpdeform.batch import load_manifest
from warpdeform.errors import InputError
from warpdeform.types import AttachmentSettings

GOOD = """
chunk-frames = 12

[defaults]
method = "attach"
smoothing = "s1"
seam-relax = true

[[shots]]
input = "sh010/hero.usda"
output = "out/sh010_hero.baked.usdc"
frames = "1:24"
influence = {elbow = 0.3}
crease-width = 0.25
no-twist-split = true

[[shots]]
name = "crowd"
input = "sh020/crowd.usda"
output = "out/crowd.usda"
method = "lbs"
"""


def write(tmp_path, text, name="batch.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_manifest_resolves_shots_paths_defaults_and_joint_options(tmp_path):
    manifest = load_manifest(write(tmp_path, GOOD))
    assert manifest.chunk_frames == 12 and len(manifest.shots) == 2
    hero, crowd = manifest.shots
    assert hero.name == "sh010_hero" and crowd.name == "crowd"
    assert hero.input == os.path.join(str(tmp_path), "sh010", "hero.usda")
    assert hero.output == os.path.join(str(tmp_path), "out", "sh010_hero.baked.usdc")
    assert hero.frames == "1:24" and crowd.frames is None
    assert hero.method == "attach" and crowd.method == "lbs"
    assert hero.settings == AttachmentSettings(smoothing="s1", split_twist=False, crease_width=0.25,
                                               influence={"elbow": 0.3})
    # seam-relax, like the joint options, is an attach default: the lbs shot does not inherit it.
    assert hero.seam_relax and "--seam-relax" in hero.bake_argv
    assert not crowd.seam_relax and "--seam-relax" not in crowd.bake_argv
    assert "--no-twist-split" in hero.bake_argv and ["--influence", "elbow=0.3"] == list(
        hero.bake_argv[hero.bake_argv.index("--influence"):][:2])


BAD = {
    "not toml": ("shots = [", "not TOML"),
    "unknown top key": ("chunks = 3\n[[shots]]\ninput='a.usda'\noutput='b.usdc'\n", "unknown key 'chunks'"),
    "no shots": ("chunk-frames = 3\n", "shots: expected one or more [[shots]] tables"),
    "no input": ("[[shots]]\noutput='b.usdc'\n", "shots[0].input: missing (required)"),
    "no output": ("[[shots]]\ninput='a.usda'\n", "shots[0].output: missing (required)"),
    "misspelt key": ("[[shots]]\ninput='a.usda'\noutput='b.usdc'\nmethd='lbs'\n", "shots[0].methd: unknown key"),
    "method choice": ("[[shots]]\ninput='a.usda'\noutput='b.usdc'\nmethod='blend'\n", "shots[0]: argument --method: invalid choice"),
    "method type": ("[[shots]]\ninput='a.usda'\noutput='b.usdc'\nmethod=3\n", "shots[0].method: expected a non-empty string"),
    "bool as text": ("[[shots]]\ninput='a.usda'\noutput='b.usdc'\nsquash='yes'\n", "shots[0].squash: expected true or false"),
    "crease range": ("[[shots]]\ninput='a.usda'\noutput='b.usdc'\ncrease-width=2.0\n", "--crease-width 2.0: must lie in [0, 1]"),
    "crease nan": ("[[shots]]\ninput='a.usda'\noutput='b.usdc'\ncrease-width=nan\n", "crease-width: expected a finite number"),
    "influence bad": ("[[shots]]\ninput='a.usda'\noutput='b.usdc'\ninfluence={elbow=-1}\n", "--influence 'elbow=-1.0'"),
    "joint option with lbs": ("[[shots]]\ninput='a.usda'\noutput='b.usdc'\nmethod='lbs'\nsquash=true\n",
                              "--squash does nothing with --method lbs"),
    "seam relax with lbs": ("[[shots]]\ninput='a.usda'\noutput='b.usdc'\nmethod='dqs'\nseam-relax=true\n",
                            "--seam-relax does nothing with --method dqs"),
    "seam relax as text": ("[[shots]]\ninput='a.usda'\noutput='b.usdc'\nseam-relax='on'\n",
                           "shots[0].seam-relax: expected true or false"),
    "empty frames": ("[[shots]]\ninput='a.usda'\noutput='b.usdc'\nframes=' '\n", "shots[0].frames: expected a non-empty"),
    "shared output": ("[[shots]]\ninput='a.usda'\noutput='b.usdc'\n[[shots]]\ninput='c.usda'\noutput='b.usdc'\n",
                      "shots[1].output: '"),
    "shared name": ("[[shots]]\nname='x'\ninput='a.usda'\noutput='b.usdc'\n[[shots]]\nname='x'\ninput='c.usda'\n"
                    "output='d.usdc'\n", "shots[1].name: 'x' is also shots[0]'s"),
    "input as default": ("[defaults]\ninput='a.usda'\n[[shots]]\ninput='a.usda'\noutput='b.usdc'\n",
                         "defaults.input: set per shot"),
    "chunk zero": ("chunk-frames = 0\n[[shots]]\ninput='a.usda'\noutput='b.usdc'\n", "chunk-frames: expected a whole number >= 1"),
    "max samples text": ("[[shots]]\ninput='a.usda'\noutput='b.usdc'\nmax-samples='10'\n", "shots[0].max-samples: expected a whole number"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_manifests_are_refused_in_one_line(tmp_path, case):
    text, expected = BAD[case]
    with pytest.raises(InputError) as caught:
        load_manifest(write(tmp_path, text))
    message = str(caught.value)
    assert "\n" not in message and "batch.toml: " in message, message
    assert expected in message, message


def test_unreadable_manifests(tmp_path):
    with pytest.raises(InputError, match="no such manifest"):
        load_manifest(tmp_path / "none.toml")
    with pytest.raises(InputError, match="is a folder"):
        load_manifest(tmp_path)
