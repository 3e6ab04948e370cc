from tritex.cli import main

raise SystemExit(main())
