"""Time stepping: the compiled kernel (kernel.py) and the Python driver around it (run.py)."""
