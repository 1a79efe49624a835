"""The shipped configuration as package data (installed as ``dedc_hil_config``): daemon and
emulator configs, EDS, DBC, scenarios, the systemd unit. Read through dedc_hil.resources."""
