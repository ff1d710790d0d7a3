"""companion.messaging: the service's message bus (docs/mqtt.md).

* :mod:`companion.messaging.schema`: versioned JSON messages (msgspec structs), validation on
  receipt (:func:`~companion.messaging.schema.decode_message`, ``MessageRejected`` reasons,
  :class:`~companion.messaging.schema.Validator` counters); pure, no I/O.
* :mod:`companion.messaging.bus`: topics ``fleet/<vehicle>/...``, the ``Bus`` protocol,
  ``Subscription`` and the embedded ``InProcessBus``.
* :mod:`companion.messaging.mqtt_bus`: ``MqttBus`` on aiomqtt (reconnects, QoS 1 outbox, last
  will) and ``MqttParams`` (TOML ``[mqtt]`` or a broker URL).
* :mod:`companion.messaging.gcs`: ground-station coroutines behind ``companion gcs``.

Nothing is imported here, so ``import companion.messaging.schema`` does not load aiomqtt.
"""
