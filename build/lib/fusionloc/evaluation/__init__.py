"""Evaluation: metrics, `fusionloc eval`, reports, plots and single-frame prediction."""
