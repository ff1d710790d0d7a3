"""Shared test fixtures: MQTT brokers only.

The fixtures (``mqtt_broker``, ``mosquitto``, ``make_mosquitto``, ``mqtt_vehicle_id``) live in
the pytest plugin :mod:`companion.messaging.testing`, which pyproject's ``addopts`` loads for
``tests/`` and ``sitl_tests/`` alike; listing it here too keeps ``tests/`` working without it.
"""

pytest_plugins = ["companion.messaging.testing"]
