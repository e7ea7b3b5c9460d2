"""The real things behind roverd.ports: camera, motor link transports, remote channels."""
