"""Encoder service: CLIP image/text encoding behind gRPC, with dynamic batching and a model registry.

``service.EncoderService`` is the in-process API, ``server`` its gRPC front, ``cli`` the
``ovsg encoder`` command; the client lives in ``ovsg.common.encoder_client``.
"""
