"""Pruning-weight (vigor) estimation, paper §IV-D and §V-B, in the order the data flows:

`features` (the five features per vine, the true-feature ceiling), `model` (VigorModel and
the repeated random splits), `report` (Table I, Fig. 8), `export` (training data for
learned predictors) and `dataset` (the PyTorch `Dataset` over that export). `cli` and
`commands/` are the `vine vigor` group and `vine data export-pw`.
"""
