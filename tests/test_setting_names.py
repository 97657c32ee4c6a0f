"""A setting an error names (`image_size`) reaches each surface as that surface's own option."""

import lerobot_env_hodor_kitchen  # noqa: F401  (installs the plugins' error hook with the env's fields)
import lerobot_policy_hodor  # noqa: F401
from hodor_schemas.errors import HodorError, name_settings
from lerobot_policy_hodor.errors import excepthook


def test_known_settings_become_options_and_the_others_keep_their_name():
    flags = {"image_size": "--image-size", "lr": "--policy.lr"}
    assert name_settings("`image_size` 0 must be positive; lower `lr` or `other` (see `hodor eval`)", flags) == \
        "--image-size 0 must be positive; lower --policy.lr or `other` (see `hodor eval`)"


def test_the_hodor_cli_names_the_flag_of_the_command_that_ran(cli, tmp_path):
    code, _, err = cli("sim", "record", "--task", "microwave", "--episodes", "1", "--image-size", "0", "--out", tmp_path / "d")
    assert code == 2 and err.strip() == "error: --image-size 0 must be positive"
    code, _, err = cli("train", "--cache", tmp_path / "none.zarr", "--out", tmp_path / "r", "--steps", "0")
    assert code == 2 and err.strip() == "error: --steps must be at least 1 (got 0)"


def test_the_lerobot_plugins_name_their_options(capsys):
    excepthook(HodorError, HodorError("`max_steps` 0 must be positive; lower `lr`, not `steps_taken`"), None)
    assert capsys.readouterr().err.strip() == "error: --env.max_steps 0 must be positive; lower --policy.lr, not `steps_taken`"
