"""The ovsg library: RGB-D datasets and archives, fusion, segmentation, view association, crops,
entropy and the per-object selection strategies, and ``stages`` (SceneParams -> the calls).

It imports only ``ovsg.common``; services and tools build on it (``tests/unit/test_layout.py``).
"""
