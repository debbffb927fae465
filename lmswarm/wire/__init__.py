"""What agents say to each other: the Psi packet (eq. 13) and its byte codec."""
