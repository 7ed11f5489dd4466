"""`python -m ssmr_codegen.firmware`: write the firmware folder."""

from ssmr_codegen.firmware.writer import main

raise SystemExit(main())
