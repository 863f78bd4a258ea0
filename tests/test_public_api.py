"""The public API: every buffer, agent class and entry point a user needs comes from
``lcer``; importing it stays light (no JAX until an SBX agent class is asked for)."""

import subprocess
import sys

import pytest

import lcer


def test_everything_in_all_is_importable_from_lcer():
    for name in lcer.__all__:
        assert getattr(lcer, name) is not None, name
    from lcer import (  # noqa: F401  the imports the issue asked for
        HerLCERReplayBuffer,
        HerMBPOReplayBuffer,
        HerNMERReplayBuffer,
        MBPOCallback,
        MBPOReplayBuffer,
        PrioritizedReplayBuffer,
    )


def test_the_lazy_names_load_on_first_use_and_only_then_import_jax():
    code = (
        "import sys, lcer; assert 'jax' not in sys.modules; "
        "from lcer import PERSAC, TorchPERSAC, run_suite, write_report; "
        "assert 'jax' in sys.modules and PERSAC.__name__ == 'PERSAC'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="NoSuchBuffer"):
        lcer.NoSuchBuffer  # noqa: B018
