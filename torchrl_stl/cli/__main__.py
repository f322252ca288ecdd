from torchrl_stl.cli import main

raise SystemExit(main())
