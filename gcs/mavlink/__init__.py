"""MAVLink and PX4: PX4's conventions, the codec and signing, connection URLs, carriers and
links. Imports only the core."""
