"""Evaluation against Replica ground truth: the paper's mIOU, F-mIOU and mAcc (supplement eqs. 1-3)
of a served scene under three protocols (paper, ConceptGraphs, HOV-SG), and the paper's
classification Studies 1-3 over every selection strategy. See docs/evaluation.md."""
