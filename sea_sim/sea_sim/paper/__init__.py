"""The paper's reproduction: Table III (in-process, on stress plants, from
recordings), the search over the paper's open readings, its figures, the demo."""
