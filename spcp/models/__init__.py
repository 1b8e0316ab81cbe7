"""Color prediction models: SPCP-ANN and the six baselines, behind one interface."""
