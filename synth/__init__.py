"""qcar-synth: certified LMI synthesis of the T-S fuzzy H-infinity gains (see synth.lmis for the LMIs)."""
