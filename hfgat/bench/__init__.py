"""The benchmarks (``hfgat bench``). This step only moves ``hfgat/bench.py`` into the
package (as ``consensus.py``, the biggest family it splits into next, so that its history
follows); until the split, the package hands out that module's names as before."""

from . import consensus as _moved

globals().update({k: v for k, v in vars(_moved).items() if not k.startswith("__")})
