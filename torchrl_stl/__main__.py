from torchrl_stl.recipes.cli import main

raise SystemExit(main())
