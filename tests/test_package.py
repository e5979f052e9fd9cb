import subprocess
import sys

import kstereo


def test_public_names_resolve():
    for name in kstereo.__all__:
        assert getattr(kstereo, name) is not None, name


def test_core_imports_stay_light():
    code = (
        "import sys, kstereo\n"
        "from kstereo import ZNCCCostVolume, HierarchicalZNCCMatcher, FastContextAggregation, BayesianRefiner\n"
        "from kstereo import StereoPipeline, MixtureSigmaNLL\n"
        "print(sorted(m for m in ('lightning', 'hydra', 'kornia', 'matplotlib', 'cv2') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
