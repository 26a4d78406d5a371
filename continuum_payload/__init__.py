"""The product's lowest floor: what every package of continuum-payload (``arm``,
``estimation``, ``mavlink_bridge``, ``payload_app``) may import, and which imports none of
them. Today that is only :mod:`continuum_payload.errors`, the one exception tree."""
