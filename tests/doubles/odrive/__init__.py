"""An ODrive axis speaking CAN Simple on python-can's virtual bus."""
