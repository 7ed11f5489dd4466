"""The controller as a standalone C library (``make firmware`` -> dist/firmware/).

``writer`` renders the folder, ``transform`` rewrites CasADi's C into strict real-type
generic C, ``native`` compiles the same step into a shared library for Python (ctypes),
runs sampled-data closed loops with it and measures it.
"""
