"""core/ must never import bpy or mathutils (it runs and is tested without Blender)."""
import subprocess
import sys
import textwrap


def test_core_imports_without_bpy(repo):
    code = textwrap.dedent(f"""
        import importlib, importlib.abc, importlib.util, pkgutil, sys
        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path, target=None):
                if name.split('.')[0] in ('bpy', 'mathutils', 'bmesh', 'bpy_extras'):
                    raise ImportError('core imported ' + name)
        sys.meta_path.insert(0, Block())
        import runpy
        runpy.run_path({str(repo / 'cli.py')!r})['load_package']()
        import momo_prt.core as core
        names = [m.name for m in pkgutil.walk_packages(core.__path__, 'momo_prt.core.')]
        for n in names:
            importlib.import_module(n)
        print(' '.join(names))
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    names = r.stdout.split()
    assert len(names) >= 20, names
    # every sub-package is walked, not only core's top level
    assert "momo_prt.core.fitting.pipeline.fitter" in names and "momo_prt.core.experiments.quantitative" in names
