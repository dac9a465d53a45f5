"""The paper's own published numbers, to be compared with and never fitted to.

Viridi, Widayani and Khotimah, Table 1: Y1 of six configurations of the 15-grain strip
(k1 = 1e-2, k2 = 1e-5, k_r = 50, k_v = 0.5), in the order printed, with the C printed
beside each (the third row's printed 0.2 is 0.267 by Eq. 13: it has four interstitials).
"""

from __future__ import annotations

TABLE1_Y1: dict[str, float] = {
    "000 00 000 00 000 00": 0.0024,
    "000 10 100 10 000 00": 0.008,
    "000 10 011 10 000 00": 0.0122,
    "000 10 001 10 000 00": 0.0069,
    "000 10 101 11 100 00": 0.0003,
    "000 10 111 11 111 00": 0.0026,
}
TABLE1_C_PRINTED: dict[str, float] = {
    "000 00 000 00 000 00": 0.0,
    "000 10 100 10 000 00": 0.2,
    "000 10 011 10 000 00": 0.2,
    "000 10 001 10 000 00": 0.2,
    "000 10 101 11 100 00": 0.4,
    "000 10 111 11 111 00": 0.6,
}
