"""MAVLink 2 on the wire: the one codec (pymavlink's common dialect as encoder/decoder) and PX4's mode encoding.

Every process encodes through :class:`~mavwire.codec.Codec` and decodes through it; nothing else
touches pymavlink's ``MAVLink`` object.
"""
