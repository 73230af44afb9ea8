"""The wire: CDR encoding and decoding of the 400 Hz messages, message <-> core-type conversions, and the
sampling of subscriptions (``TopicSampler``, cycle keys)."""
