from stagecraft_cli.cli import main

main()
