"""Options made from config fields (`hodor_cli.options`, the plugin's config): their defaults and help are the fields' own."""

import dataclasses
import typing

import pytest
import typer.main
from typer.testing import CliRunner

from hodor_cli import precompute_cmd, train_cmd  # noqa: F401  (registers the commands)
from hodor_cli.base import app
from hodor_cli.options import SettingValues, setting_options
from hodor_pre.precompute_config import ExecutorConfig, PrecomputeConfig, resolve_config
from hodor_pre.stage_configs import AutoMaskConfig, PartRules
from hodor_schemas import HodorError
from hodor_schemas.settings import POLICY, default_of, setting, setting_of, settings
from hodor_train.config import InputsConfig, PolicyConfig, TrainConfig
from lerobot_policy_hodor.configuration_hodor import HodorConfig

PRECOMPUTE_SETTINGS = (PrecomputeConfig, AutoMaskConfig, PartRules, ExecutorConfig)
TRAIN_SETTINGS = (InputsConfig, PolicyConfig, TrainConfig)


def click_params(command: str) -> dict:
    return {p.name: p for p in typer.main.get_command(app).commands[command].params}


def test_every_precompute_setting_is_an_option_with_its_help_and_each_presets_default():
    params = click_params("precompute")
    rows = [(cls, field, setting) for cls in PRECOMPUTE_SETTINGS for field, _, setting in settings(cls)]
    assert len(rows) > 25
    for cls, field, setting in rows:
        option = params[field.name]
        assert option.help.startswith(setting.help) and setting.help, field.name
        if cls is ExecutorConfig or field.name == "preset":
            assert option.default == field.default and option.help == setting.help, field.name
        else:  # left out, the preset gives it: the help says what each preset gives
            assert option.default in (None, False) and "Default: " in option.help, field.name
    assert params["input_size"].help.endswith("Default: 224 (paper, tiny-random), 448 (offline).")
    assert params["inside"].opts == ["--part-inside"] and params["boxes_file"].opts == ["--boxes"]
    # precompute's own options named like a field: --device, which may be auto (resolved by the CLI)
    fields = {f.name for cls in PRECOMPUTE_SETTINGS for f in dataclasses.fields(cls) if setting_of(f) is None}
    assert {name for name in params if name in fields} == {"device"}


def test_precompute_takes_the_presets_values_except_those_given(cli, monkeypatch, tmp_path):
    import hodor_pre.precompute

    configs = []

    def stop(dataset, out, cfg, executor, **kwargs):
        configs.append((cfg, executor))
        raise HodorError("stop here")

    monkeypatch.setattr(hodor_pre.precompute, "run_precompute", stop)
    run = ("precompute", "--dataset", tmp_path, "--out", tmp_path / "c.zarr", "--preset", "offline")
    cli(*run)
    cli(*run, "--mask-size", "64", "--max-parts", "3", "--points-per-object", "2", "--store-dense", "--part-inside", "0.25")
    (plain, local), (given, _) = configs
    assert plain == resolve_config("offline", {"device": plain.device}) and local == ExecutorConfig()
    assert (plain.input_size, plain.parts.max_parts, plain.store_dense, plain.mask_size) == ((448, 448), 6, False, (112, 112))
    assert given == resolve_config("offline", {
        "device": plain.device, "mask_size": (64, 64), "store_dense": True,
        "parts": {"max_parts": 3, "inside": 0.25}, "auto_masks": {"points_per_object": 2},
    })


def test_every_training_setting_is_an_option_of_hodor_train_and_of_the_plugin():
    """Both surfaces are made from the fields: each setting reaches both with the field's default and help."""
    params, plugin = click_params("train"), {f.name: f for f in dataclasses.fields(HodorConfig)}
    names = [(field, kind, setting) for cls in TRAIN_SETTINGS for field, kind, setting in settings(cls)]
    assert len(names) > 30
    for field, kind, setting in names:
        option = params[field.name]
        assert option.help == setting.help and setting.help, field.name
        default = default_of(field)
        if default is dataclasses.MISSING:
            assert option.required or field.name == "cache", field.name  # a resumed run has its own cache
        elif typing.get_origin(kind) is tuple:
            assert option.default is None and not option.required, field.name  # unset: the field's default
        else:
            assert option.default == default, field.name
        if setting.lerobot == POLICY:
            assert plugin[field.name].default == default, field.name
            assert plugin[field.name].metadata["custom_args"]["help"] == setting.help.replace("%", "%%"), field.name
        else:
            # Not made from the setting: LeRobot's own option (or the plugin's own cache field) carries it.
            assert field.name not in plugin or "custom_args" not in plugin[field.name].metadata, field.name
    assert getattr(HodorConfig(), "horizon") == PolicyConfig.__dataclass_fields__["horizon"].default


def test_a_new_setting_reaches_a_command_by_its_declaration_alone():
    @dataclasses.dataclass
    class Knobs:
        speed: float = setting(0.5, help="How fast.")
        widths: tuple[int, ...] = setting((), help="Some widths.")
        names: tuple[str, ...] = setting((), help="Some names.")
        quiet: bool = setting(False, help="Say less.")
        hidden: int = 3

    seen = {}
    toy = typer.Typer()

    @toy.command()
    @setting_options(Knobs)
    def run(settings: SettingValues, verbose: bool = typer.Option(False, "--verbose")) -> None:
        seen.update(settings.of(Knobs), given=settings.given, verbose=verbose)

    runner = CliRunner()
    assert "How fast." in runner.invoke(toy, ["--help"]).output and "--hidden" not in runner.invoke(toy, ["--help"]).output
    done = runner.invoke(toy, ["--speed", "2", "--widths", "4,2,3-5", "--names", "a", "--names", "b", "--quiet", "--verbose"])
    assert done.exit_code == 0, done.output
    assert seen == {"speed": 2.0, "widths": (4, 2, 3, 4, 5), "names": ("a", "b"), "quiet": True,
                    "given": {"speed", "widths", "names", "quiet"}, "verbose": True}
    runner.invoke(toy, [])
    assert seen["speed"] == 0.5 and seen["widths"] == () and seen["names"] == () and seen["given"] == frozenset()
    bad = runner.invoke(toy, ["--widths", "4,x"])
    assert bad.exit_code != 0 and "--widths '4,x' is not a list of integers" in str(bad.exception)


def test_a_preset_setting_is_none_unless_given_and_only_picks_settings():
    @dataclasses.dataclass
    class Knobs:
        speed: float = setting(0.5, help="How fast.")
        loud: bool = setting(False, flag="--loud", help="Say more.")
        other: int = setting(1, help="Not taken.")

    seen = {}
    toy = typer.Typer()

    @toy.command()
    @setting_options(Knobs, only=frozenset({"speed", "loud"}), preset_note=lambda cls, name: f"Default: the preset's {name}.")
    def run(settings: SettingValues) -> None:
        seen.update(settings.values)

    runner = CliRunner()
    assert "How fast. Default: the preset's speed." in " ".join(runner.invoke(toy, ["--help"], terminal_width=300).output.split())
    assert runner.invoke(toy, []).exit_code == 0 and seen == {"speed": None, "loud": None}
    assert runner.invoke(toy, ["--speed", "2", "--loud"]).exit_code == 0 and seen == {"speed": 2.0, "loud": True}
    assert runner.invoke(toy, ["--other", "3"]).exit_code != 0
    with pytest.raises(TypeError, match="missing is no setting of Knobs"):
        setting_options(Knobs, only=frozenset({"speed", "missing"}))(lambda settings: None)


def test_the_cli_builds_its_options_without_importing_torch():
    """Every command's options come from imported config dataclasses: none of them may pull in torch (`hodor --help`)."""
    import subprocess
    import sys

    code = "import sys, hodor_cli.app; assert 'torch' not in sys.modules, 'torch imported'"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
