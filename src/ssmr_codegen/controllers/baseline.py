"""What the baseline laws share, standard library only: their state and signal layout.

A baseline runs in the default law's state and signal layout (x, y of
:mod:`ssmr_codegen.layout`), so every recorded column, metric, figure and result file is the
same for every law and the runtime needs no second layout:

* its one state is the integral velocity error e_z (19), the NTSMC's first two states;
  the NTSMC's bound estimates b0_hat, b1_hat are carried with rate 0 (unused);
* the recorded ``S`` is the law's sliding surface (``smc``) or, for a law without one, the
  velocity error e_z_dot = eta_c - eta (19); ``S_dot`` is its rate along the true motion;
  the adaptation rates are 0.

Its own gains are an extra parameter block ``law_gains`` appended to p (the default law's
gains in p are ignored), read from law-prefixed keys of ``[gains]`` (``pi_kp``, ...).
"""

from __future__ import annotations

from ssmr_codegen.controllers import ntsmc

#: the states x_c (as the default's; only e_z is integrated)
STATES = ntsmc.STATES
#: the signals (as the default's: S is the law's surface or velocity error)
SIGNALS = ntsmc.SIGNALS
RECORD = ntsmc.RECORD
