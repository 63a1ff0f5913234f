"""What the methods are built from: batched ensembles, the RDR term, population strategies."""
