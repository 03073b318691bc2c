from fieldnav.cli import main

main()
