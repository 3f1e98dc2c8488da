"""Evaluation of a segmented, labelled scene against Replica ground truth: the paper's mIOU, F-mIOU
and mAcc (supplement eqs. 1-3) under three protocols (paper, ConceptGraphs, HOV-SG).
See docs/selection.md, "Evaluation"."""
