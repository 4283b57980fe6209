"""``python -m sac_fmu.campaign SPEC.toml ...`` (the same as ``sac-fmu campaign``)."""
import sys

from sac_fmu.campaign import main

sys.exit(main())
