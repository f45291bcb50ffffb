import sys

from tossingbot.cli import main

sys.exit(main())
