"""LAN deployment: certificates for mutual TLS, and the zenoh access-control policy."""
