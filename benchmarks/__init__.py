"""Head-to-head benchmark of EMOS, PGMORL, CAPQL and GPI-LS under one evaluation protocol."""
