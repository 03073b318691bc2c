from fieldnav.app.entry import main

main()
