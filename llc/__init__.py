"""The low-level controller: the 8 kHz time-division scheduler, its pulse engines, control
laws, clocks and the tick loop that joins them to a HAL."""
