"""What the vehicle flies in and how it sees itself: wind and turbulence, sensor errors."""
