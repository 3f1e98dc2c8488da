"""Selection service: per-view entropy over the entropy prompt list, per-object feature selection
(min entropy by default, the paper's other strategies on request), labelling, and writing object
nodes and features to the store. See docs/selection.md."""
