from deftrack_cli.cli.app import main

main()
