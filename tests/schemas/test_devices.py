import subprocess
import sys

import pytest
import torch

from hodor_schemas import HodorError, resolve_device


def test_resolve_device():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    if not torch.cuda.is_available():
        with pytest.raises(HodorError, match="`device` cuda:0: no CUDA device is available here; use cpu"):
            resolve_device("cuda:0")


def test_importing_the_schema_does_not_import_torch():
    code = "import sys, hodor_schemas; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)
