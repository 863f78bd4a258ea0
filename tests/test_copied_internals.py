"""PER SAC copies parts of SBX's and SB3's SAC training step (the weighted critic loss
needs them, and neither exposes a hook). The copies follow sbx-rl 0.28.0 and
stable-baselines3 2.9.2 (pyproject bounds both below their next minor release); this test
fails as soon as an installed release changes the source they mirror, so that the copy is
re-derived instead of silently drifting from the baseline it must equal."""

import hashlib
import inspect

import pytest

MIRRORED = {  # upstream function -> first 16 hex digits of the SHA-256 of its source
    "sbx.SAC.train": "dadd51463b83b604",
    "sbx.SAC.update_critic": "a4522e2a6892473c",
    "sbx.SAC._train": "1a0cd3938bf04bc6",
    "stable_baselines3.SAC.train": "0ac7abe1c18ba7fe",
}


def _source(path: str) -> str:
    module, cls, name = path.split(".")
    owner = getattr(__import__(module), cls)
    fn = getattr(owner, name)
    return inspect.getsource(getattr(fn, "__wrapped__", fn))


@pytest.mark.parametrize("path", sorted(MIRRORED))
def test_the_upstream_source_that_per_sac_copies_is_unchanged(path):
    digest = hashlib.sha256(_source(path).encode()).hexdigest()[:16]
    assert digest == MIRRORED[path], (
        f"{path} changed upstream: re-derive lcer.agents' PER SAC from it and update "
        "MIRRORED (and the version bounds in pyproject.toml)"
    )
