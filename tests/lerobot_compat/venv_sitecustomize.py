"""Copied by .ci/setup-lerobot.sh into .venv-lerobot as sitecustomize.py (not used elsewhere).

torchvision from PyPI registers fake (meta) kernels for its C++ ops with
``torch.library.register_fake``; beside the CPU torch 2.13 wheel those ops do not exist and the
import raises ("operator torchvision::nms does not exist"). While the torchvision package itself
is being executed, ``register_fake`` is swapped for a decorator that does nothing. Nothing else is
touched, and torch is imported only when torchvision is.
"""

import importlib.abc
import sys


def _no_op_register_fake(op, fn=None, /, *args, **kwargs):
    if fn is not None:
        return fn
    return lambda f: f


class _TorchvisionImportGuard(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name != "torchvision":
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(name, path, target)
            if spec is not None:
                break
        else:
            return None
        real_exec = spec.loader.exec_module

        def exec_module(module):
            import torch.library

            real = torch.library.register_fake
            torch.library.register_fake = _no_op_register_fake
            try:
                real_exec(module)
            finally:
                torch.library.register_fake = real

        spec.loader.exec_module = exec_module
        return spec


sys.meta_path.insert(0, _TorchvisionImportGuard())
