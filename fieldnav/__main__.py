from fieldnav.app.cli import main

main()
