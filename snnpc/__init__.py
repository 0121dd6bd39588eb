"""snnpc: the pipeline and command line that join `quadrotor_gym`, `gps` and `snn_policy`.

This is the only package that imports all three; each of them stands alone.
"""

__version__ = "0.1.0"
