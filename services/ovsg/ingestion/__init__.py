"""Ingestion worker: archive intake, RGB-D decoding, mapping, segmentation, views and crops."""
