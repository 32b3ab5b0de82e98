"""A ZLAC8015D-like Modbus drive on pymodbus' own server and datastore."""
