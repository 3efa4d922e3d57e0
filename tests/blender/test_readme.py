"""The README's first fit from the command line, run as it stands there (the photo: the
astronaut, public domain, taken from the scikit-image wheel)."""
import os
import re
import shutil
import subprocess
import sys

import pytest


@pytest.mark.slow
@pytest.mark.lane_b      # CI's lanes evened out (testing.md)
def test_the_readme_first_fit_commands_run_and_write_what_it_says(repo, tmp_path):
    sys.path.insert(0, str(repo / "tools"))
    import fetch_astronaut
    cache = repo / ".cache" / "data"
    fetch_astronaut.fetch(str(cache))
    shutil.copy(cache / "astronaut.png", tmp_path / "photo.png")
    text = (repo / "README.md").read_text()
    section = text[text.index("## A first fit from the command line"):text.index("## The tutorial's experiments")]
    block = re.search(r"```bash\n(.*?)```", section, re.S).group(1)
    commands = re.sub(r"\\\n\s*", " ", block).strip().splitlines()
    assert len(commands) == 5 and all(c.startswith("./run cli ") for c in commands)
    for command in commands:
        args = command.split("#")[0].split()[2:]
        r = subprocess.run([sys.executable, str(repo / "cli.py"), *args], cwd=tmp_path, capture_output=True,
                           text=True, timeout=600, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
        assert r.returncode == 0, (command, r.stderr[-2000:])
    fit = tmp_path / "out" / "fit"
    for name in ("fit.rps", "fit.png", "albedo.png", "compare.png", "summary.json", "trace.csv"):
        assert (fit / name).exists(), name
    assert {"texture_albedo.png", "texture_photo.png", "face.obj", "face.glb"} <= set(os.listdir(tmp_path / "out" / "textures"))
