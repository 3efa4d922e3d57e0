"""Build the Blender extension zips, one per platform, with h5py and scipy bundled (and
embreex, the fast ray caster, on the platforms it has wheels for).

    .venv/bin/python tools/build_extension.py [--out dist] [--wheel-cache DIR]

Steps: copy the add-on into a staging folder — only files git tracks, less the manifest's
``paths_exclude_pattern`` (so demo output, caches and screenshots of a used checkout never
reach a zip) — ``pip download`` the wheels for each platform and each Python that the
supported Blender versions run (3.11: Blender 4.2–5.0; 3.13: 5.1+ and distributions' builds
such as Debian 13's 4.3), write their list and the platforms into the staged manifest
(generated, never hand-edited), add the landmark detector's model files (``face_models/``,
taken from the mediapipe 0.10.21 wheel by ``fetch_face_models.py``), then run Blender's own extension CLI (``blender_ext.py`` from
the bpy wheel) ``build --split-platforms`` and ``validate`` each zip.

One zip per platform carries the wheels of both Pythons: Blender's extension installer
(4.2 and later) installs only the wheels whose Python tag matches the running Python, and
computes the extension's ``python_versions`` from the wheel names, so the zip is accepted by
3.11 and 3.13 Blenders alike.
"""
from __future__ import annotations

import argparse
import fnmatch
import glob
import os
import shutil
import subprocess
import sys
import tomllib

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# h5py 3.15.1 vendors HDF5 1.14 (3.16 vendors HDF5 2.0). Distributions' Blender builds link the
# distribution's HDF5 1.14 (Debian 13's 4.3.2: libhdf5_serial.so.310), whose symbols then take
# precedence over the wheel's copy: with a 2.0 wheel `import h5py` fails ("Not a datatype"),
# with a 1.14 wheel it runs against the already loaded 1.14 library.
WHEELS = ["h5py==3.15.1", "scipy==1.17.1"]
OPTIONAL_WHEELS = ["embreex==4.4.0.post1"]     # no macOS arm64 wheel: Blender's BVH is used there
PYTHONS = ["3.11", "3.13"]                     # Blender 4.2–5.0 / Blender 5.1+ (and Debian 13's 4.3)
# manifest platform -> pip platform tags (first match wins)
PLATFORMS = {
    "linux-x64": ["manylinux_2_28_x86_64", "manylinux_2_17_x86_64"],
    "windows-x64": ["win_amd64"],
    "macos-arm64": ["macosx_12_0_arm64", "macosx_11_0_arm64"],
}


def blender_ext_script() -> str:
    """Blender's extension CLI inside the bpy wheel (needs only the standard library)."""
    for base in sys.path:
        hits = glob.glob(os.path.join(base, "bpy", "*", "scripts", "addons_core", "bl_pkg", "cli",
                                      "blender_ext.py"))
        if hits:
            return hits[0]
    raise SystemExit("error: blender_ext.py not found: run with the bpy venv's python")


def _excluded(rel: str, patterns) -> bool:
    rel = rel.replace(os.sep, "/")
    name = rel.rsplit("/", 1)[-1]
    for p in patterns:
        if p.startswith("/"):
            q = p[1:].rstrip("/")
            if rel == q or rel.startswith(q + "/") or fnmatch.fnmatch(rel, q):
                return True
        elif p.endswith("/"):
            if p[:-1] in rel.split("/")[:-1] or name == p[:-1]:
                return True
        elif fnmatch.fnmatch(name, p):
            return True
    return False


def tracked_files(root: str = ROOT) -> list:
    """The files git tracks in ``root`` (relative, '/'-separated), as in the working tree."""
    try:
        out = subprocess.run(["git", "-C", root, "ls-files", "-z", "--cached"], capture_output=True,
                             check=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        raise SystemExit(f"error: {root}: the zip is staged from the files git tracks, "
                         f"and 'git ls-files' failed ({e})") from None
    return [f for f in out.decode("utf-8").split("\0") if f and os.path.isfile(os.path.join(root, f))]


def addon_files(patterns, root: str = ROOT) -> list:
    """What goes into a zip: tracked files less the manifest's exclude patterns."""
    keep = []
    for rel in tracked_files(root):
        parts = rel.split("/")
        dirs = ["/".join(parts[:i]) for i in range(1, len(parts))]
        if any(_excluded(d + "/", patterns) or _excluded(d, patterns) for d in dirs) or _excluded(rel, patterns):
            continue
        keep.append(rel)
    return sorted(keep)


def stage_sources(stage: str, patterns) -> None:
    for rel in addon_files(patterns):
        os.makedirs(os.path.join(stage, os.path.dirname(rel)), exist_ok=True)
        shutil.copy2(os.path.join(ROOT, rel), os.path.join(stage, rel))


def _cached_wheel(cache: str, pkg: str, version: str, cp: str, tag: str):
    arch = tag.split("_", 3)[-1] if tag.startswith(("manylinux", "macosx")) else tag
    cands = [w for w in glob.glob(os.path.join(cache, f"{pkg}-{version}-{cp}-*.whl"))
             if arch in w and ("win" in tag) == ("win" in w)]
    return os.path.basename(sorted(cands)[-1]) if cands else None


def download_wheels(cache: str) -> dict:
    """{platform: [wheel file names]} for every Python in PYTHONS, downloaded into ``cache``
    (a wheel already there is reused without asking the index)."""
    os.makedirs(cache, exist_ok=True)
    out = {}
    for platform, tags in PLATFORMS.items():
        names = []
        for python in PYTHONS:
            cp = "cp" + python.replace(".", "")
            for req in WHEELS + OPTIONAL_WHEELS:
                pkg, version = req.split("==")
                got = None
                for tag in tags:
                    got = _cached_wheel(cache, pkg, version, cp, tag)
                    if got:
                        break
                    cmd = [sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--only-binary=:all:",
                           "--python-version", python, "--implementation", "cp", "--platform", tag,
                           "-d", cache, req]
                    if subprocess.run(cmd, capture_output=True, text=True).returncode != 0:
                        continue
                    got = _cached_wheel(cache, pkg, version, cp, tag)
                    if got:
                        break
                if got is None:
                    if req in OPTIONAL_WHEELS:
                        print(f"note: no {req} {cp} wheel for {platform}; that zip goes without it on "
                              f"Python {python}", file=sys.stderr)
                        continue
                    raise SystemExit(f"error: no {req} {cp} wheel for {platform} (tags {tags})")
                names.append(got)
        out[platform] = names
    return out


def write_manifest(stage: str, wheels: dict) -> None:
    path = os.path.join(stage, "blender_manifest.toml")
    with open(path, encoding="utf-8") as f:
        text = f.read()
    lines = text.splitlines()
    first_table = next(i for i, l in enumerate(lines) if l.strip().startswith("["))
    gen = ["# generated by tools/build_extension.py", "platforms = [" +
           ", ".join(f'"{p}"' for p in wheels) + "]", "wheels = ["]
    gen += [f'  "./wheels/{w}",' for names in wheels.values() for w in names]
    gen += ["]", ""]
    text = "\n".join(lines[:first_table] + gen + lines[first_table:]) + "\n"
    tomllib.loads(text)  # must stay valid TOML
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(ROOT, "dist"))
    ap.add_argument("--wheel-cache", default=os.path.join(os.path.expanduser("~"), ".cache", "momo_prt", "wheels"))
    args = ap.parse_args(argv)
    with open(os.path.join(ROOT, "blender_manifest.toml"), "rb") as f:
        manifest = tomllib.load(f)
    patterns = manifest.get("build", {}).get("paths_exclude_pattern", [])
    stage = os.path.join(ROOT, "build", "stage", manifest["id"])
    shutil.rmtree(os.path.dirname(stage), ignore_errors=True)
    stage_sources(stage, patterns)
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import fetch_face_models           # MediaPipe's model files (Apache-2.0), not in git
    fetch_face_models.fetch(os.path.join(stage, "face_models"), args.wheel_cache)
    wheels = download_wheels(args.wheel_cache)
    os.makedirs(os.path.join(stage, "wheels"), exist_ok=True)
    for names in wheels.values():
        for w in names:
            shutil.copy2(os.path.join(args.wheel_cache, w), os.path.join(stage, "wheels", w))
    write_manifest(stage, wheels)
    os.makedirs(args.out, exist_ok=True)  # blender_ext fails if the folder is missing
    for old in glob.glob(os.path.join(args.out, f"{manifest['id']}-*.zip")):
        os.remove(old)
    script = blender_ext_script()
    subprocess.run([sys.executable, script, "build", "--source-dir", stage, "--output-dir", args.out,
                    "--split-platforms"], check=True)
    zips = sorted(glob.glob(os.path.join(args.out, f"{manifest['id']}-{manifest['version']}-*.zip")))
    if len(zips) != len(PLATFORMS):
        raise SystemExit(f"error: expected {len(PLATFORMS)} zips, got {zips}")
    for z in zips:
        subprocess.run([sys.executable, script, "validate", z], check=True)
    for z in zips:
        print(z)


if __name__ == "__main__":
    main()
