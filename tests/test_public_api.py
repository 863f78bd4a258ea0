"""The public API: every buffer, agent class and entry point a user needs comes from
``lcer``; importing it stays light (nothing heavy until a name is asked for), and so does the
command line where it needs no learner."""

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


HEAVY = ("torch", "stable_baselines3", "sklearn", "jax", "sbx", "matplotlib")


def _heavy_modules_after(code: str) -> list[str]:
    out = subprocess.run(
        [sys.executable, "-c", f"{code}\nimport sys; print(' '.join(sorted(sys.modules)))"],
        check=True,
        capture_output=True,
        text=True,
        timeout=120,
    ).stdout.split()
    return [name for name in HEAVY if name in out]


def test_each_public_name_comes_from_its_module_and_is_listed_by_dir():
    import importlib

    for name, home in lcer._HOMES.items():
        assert getattr(lcer, name) is getattr(importlib.import_module(home), name), name
    assert set(lcer.__all__) <= set(dir(lcer))


def test_the_type_checkers_imports_name_every_lazy_export():
    """``_HOMES`` and the ``TYPE_CHECKING`` block list the same names (mypy checks neither
    against the other)."""
    import ast
    import inspect

    tree = ast.parse(inspect.getsource(lcer))
    block = next(
        n for n in tree.body if isinstance(n, ast.If) and "TYPE_CHECKING" in ast.unparse(n.test)
    )
    typed = {
        (alias.name, node.module)
        for node in block.body
        if isinstance(node, ast.ImportFrom)
        for alias in node.names
    }
    public = {(name, home) for name, home in lcer._HOMES.items() if name in lcer.__all__}
    assert typed == public


def test_import_lcer_and_the_commands_that_train_nothing_load_no_learner_library(tmp_path):
    assert _heavy_modules_after("import lcer") == []
    # --help, `suite status`, a resolved config and `train`'s errors in its settings (`report`
    # loads matplotlib when it draws, not before)
    code = (
        "import lcer.cli, lcer.config, lcer.experiments.suite, lcer.experiments.status, "
        "lcer.reporting.report\n"
        "from lcer.cli import main\n"
        "main(['suite', 'status', 'locomotion-hopper', '--scale', 'first', "
        f"'--out', {str(tmp_path)!r}])\n"
        "from lcer.config import resolve_config\n"
        "resolve_config('Hopper-v5', 'lcer-rm', {}, None)\n"
        "import contextlib, io\n"
        "for argv in (['train', '--env', 'Hoper-v5', '--agent', 'sac'], "
        "['train', '--env', 'Hopper-v5', '--agent', 'lcer-xx'], "
        "['train', '--env', 'Hopper-v5', '--agent', 'sac', '--steps', '-1']):\n"
        "    with contextlib.redirect_stderr(io.StringIO()) as err:\n"
        "        try:\n"
        "            main(argv)\n"
        "        except SystemExit as stop:\n"
        "            assert stop.code == 2 and 'error' in err.getvalue(), argv\n"
        "        else:\n"
        "            raise AssertionError(argv)"
    )
    assert _heavy_modules_after(code) == []


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="NoSuchBuffer"):
        lcer.NoSuchBuffer  # noqa: B018
