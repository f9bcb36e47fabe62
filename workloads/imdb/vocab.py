"""Vocabularies for the synthetic IMDB: the real lookup tables with their real ids, and value lists.

The lookup tables are the IMDB's own (May 2013), so a JOB query that filters by id means what it
means on the real data (kind_type 1 = movie, company_type 2 = production companies, role_type 1 =
actor, info_type 101 = rating, 112 = top 250 rank). The other lists are hand-written in the IMDB's
formats; the literals the JOB queries filter on are merged in from `harvest` by the generator.
"""

from __future__ import annotations

from dataclasses import dataclass

KIND_TYPE = ("movie", "tv series", "tv movie", "video movie", "tv mini series", "video game", "episode")
COMPANY_TYPE = ("distributors", "production companies", "special effects companies", "miscellaneous companies")
ROLE_TYPE = (
    "actor",
    "actress",
    "producer",
    "writer",
    "cinematographer",
    "composer",
    "costume designer",
    "director",
    "editor",
    "miscellaneous crew",
    "production designer",
    "guest",
)
LINK_TYPE = (
    "follows",
    "followed by",
    "remake of",
    "remade as",
    "references",
    "referenced in",
    "spoofs",
    "spoofed in",
    "features",
    "featured in",
    "spin off from",
    "spin off",
    "version of",
    "similar to",
    "edited into",
    "edited from",
    "alternate language version of",
    "unknown link",
)
COMP_CAST_TYPE = ("cast", "crew", "complete", "complete+verified")
INFO_TYPE = (
    "runtimes", "color info", "genres", "languages", "certificates", "sound mix", "tech info", "countries",
    "taglines", "keywords", "alternate versions", "crazy credits", "goofs", "soundtrack", "quotes", "release dates",
    "trivia", "locations", "mini biography", "birth notes", "birth date", "height", "death date", "spouse",
    "other works", "birth name", "salary history", "nick names", "books", "agent address", "biographical movies",
    "portrayed in", "where now", "trade mark", "interviews", "article", "magazine cover photo", "pictorial",
    "death notes", "LD disc format", "LD year", "LD digital sound", "LD official retail price",
    "LD frequency response", "LD pressing plant", "LD length", "LD language", "LD review", "LD spaciality",
    "LD release date", "LD production country", "LD contrast", "LD color rendition", "LD picture format",
    "LD video noise", "LD video artifacts", "LD release country", "LD sharpness", "LD dynamic range",
    "LD audio noise", "LD color information", "LD group genre", "LD quality program",
    "LD close captions-teletext-ld-g", "LD category", "LD analog left", "LD certification", "LD audio quality",
    "LD video quality", "LD aspect ratio", "LD analog right", "LD additional information",
    "LD number of chapter stops", "LD dialogue intellegibility", "LD disc size", "LD master format",
    "LD subtitles", "LD status of availablility", "LD quality of source", "LD number of sides",
    "LD video standard", "LD supplement", "LD original title", "LD sound encoding", "LD number", "LD label",
    "LD catalog number", "LD laserdisc title", "screenplay-teleplay", "novel", "adaption", "book",
    "production process protocol", "printed media reviews", "essays", "other literature", "mpaa", "plot",
    "votes distribution", "votes", "rating", "production dates", "copyright holder", "filming dates", "budget",
    "weekend gross", "gross", "opening weekend", "rentals", "admissions", "studios", "top 250 rank",
    "bottom 10 rank",
)  # fmt: skip


def ids(table: tuple[str, ...]) -> dict[str, int]:
    """Label -> real id (ids are 1-based positions)."""
    return {label: i + 1 for i, label in enumerate(table)}


INFO_ID = ids(INFO_TYPE)
KIND_ID = ids(KIND_TYPE)
ROLE_ID = ids(ROLE_TYPE)

# Share of titles per kind (the real 2013 IMDB is mostly episodes, then movies).
KIND_SHARE = {
    "episode": 0.55, "movie": 0.27, "tv series": 0.04, "tv movie": 0.04, "video movie": 0.06,
    "tv mini series": 0.01, "video game": 0.03,
}  # fmt: skip

GENRES = (
    "Drama", "Comedy", "Documentary", "Short", "Action", "Thriller", "Horror", "Romance", "Crime", "Family",
    "Animation", "Adventure", "Sci-Fi", "Fantasy", "Mystery", "Music", "War", "Western", "Biography", "History",
    "Sport", "Musical", "Reality-TV", "Talk-Show", "News", "Game-Show", "Adult", "Film-Noir",
)  # fmt: skip

# Country (as movie_info writes it) -> (language, company country code, share of movies made there).
COUNTRIES = {
    "USA": ("English", "[us]", 0.40), "UK": ("English", "[gb]", 0.07), "Germany": ("German", "[de]", 0.06),
    "France": ("French", "[fr]", 0.06), "Japan": ("Japanese", "[jp]", 0.06), "Canada": ("English", "[ca]", 0.04),
    "Italy": ("Italian", "[it]", 0.04), "Sweden": ("Swedish", "[se]", 0.03), "Spain": ("Spanish", "[es]", 0.03),
    "India": ("Hindi", "[in]", 0.03), "Russia": ("Russian", "[ru]", 0.03), "Netherlands": ("Dutch", "[nl]", 0.02),
    "Denmark": ("Danish", "[dk]", 0.02), "Norway": ("Norwegian", "[no]", 0.02), "Poland": ("Polish", "[pl]", 0.02),
    "Australia": ("English", "[au]", 0.02), "Bulgaria": ("Bulgarian", "[bg]", 0.01),
    "Brazil": ("Portuguese", "[br]", 0.02), "Mexico": ("Spanish", "[mx]", 0.01),
    "San Marino": ("Italian", "[sm]", 0.01),
}  # fmt: skip

MONTHS = (
    "January", "February", "March", "April", "May", "June", "July", "August", "September", "October", "November",
    "December",
)  # fmt: skip

# Keywords each genre leans to (a movie's keywords are partly drawn from its main genre's list).
GENRE_KEYWORDS = {
    "Horror": ("murder", "blood", "gore", "death", "violence", "female-nudity", "hospital", "revenge", "vampire"),
    "Thriller": ("murder", "revenge", "blood", "violence", "police", "death", "murder-in-title"),
    "Crime": ("murder", "police", "violence", "revenge", "murder-in-title", "death"),
    "Action": (
        "fight",
        "violence",
        "hero",
        "martial-arts",
        "hand-to-hand-combat",
        "superhero",
        "sequel",
        "revenge",
        "marvel-cinematic-universe",
    ),
    "Sci-Fi": (
        "superhero",
        "laser",
        "web",
        "claw",
        "magnet",
        "based-on-comic",
        "marvel-comics",
        "sequel",
        "marvel-cinematic-universe",
    ),
    "Animation": ("computer-animation", "computer-animated-movie", "hero", "sequel", "character-name-in-title"),
    "Drama": ("loner", "alienation", "dignity", "nerd", "based-on-novel", "friendship", "death", "hospital"),
    "Adventure": ("hero", "sequel", "second-part", "fight", "based-on-comic", "superhero"),
    "Fantasy": ("superhero", "marvel-comics", "magnet", "web", "based-on-comic", "hero"),
    "War": ("violence", "death", "blood", "fight", "based-on-novel"),
}
COMMON_KEYWORDS = (
    "character-name-in-title", "sequel", "independent-film", "based-on-novel", "friendship", "love", "woman",
    "family-relationships", "title-spoken-by-character", "tv-special", "second-part", "new-york-city", "police",
    "father-son-relationship", "husband-wife-relationship", "based-on-play", "dog", "nudity", "surrealism", "party",
)  # fmt: skip
KEYWORD_WORDS = (
    "school", "car", "train", "gun", "dream", "island", "ghost", "money", "wedding", "prison", "doctor", "robot",
    "forest", "city", "war", "night", "snow", "river", "king", "queen", "spy", "pirate", "zombie", "alien", "witch",
    "soldier", "teacher", "horse", "boat", "bar", "hotel", "desert", "space", "music", "dance", "sport", "cat",
    "secret", "escape", "kidnapping", "chase", "explosion", "betrayal", "hostage", "courtroom", "photograph",
)  # fmt: skip

TITLE_WORDS = (
    "Love", "Night", "Day", "Life", "Man", "Woman", "World", "Story", "Time", "House", "City", "Dream", "Blood",
    "Money", "Girl", "Boy", "King", "Queen", "War", "Game", "Heart", "Dark", "Last", "First", "Lost", "Secret",
    "Road", "Summer", "Winter", "Black", "White", "Red", "Blue", "Golden", "Silent", "Wild", "Little", "Big",
    "Champion", "Loser", "Murder", "Movie", "Freddy", "Jason", "Vampire", "Mord", "Return", "Revenge", "Party",
    "Family", "Island", "River", "Star", "Fire", "Ghost", "Shadow", "Angel", "Devil", "Sea", "Moon",
)  # fmt: skip

SURNAMES = (
    "Smith", "Johnson", "Brown", "Miller", "Davis", "Wilson", "Anderson", "Taylor", "Thomas", "Moore", "Martin",
    "Jackson", "White", "Harris", "Clark", "Lewis", "Young", "Allen", "King", "Wright", "Scott", "Green", "Baker",
    "Adams", "Nelson", "Hill", "Campbell", "Mitchell", "Roberts", "Carter", "Phillips", "Evans", "Turner", "Parker",
    "Collins", "Edwards", "Stewart", "Morris", "Murphy", "Cook", "Rogers", "Bell", "Bailey", "Cooper", "Richardson",
    "Cox", "Howard", "Ward", "Peterson", "Gray", "James", "Watson", "Brooks", "Kelly", "Sanders", "Price", "Bennett",
    "Wood", "Barnes", "Ross", "Henderson", "Coleman", "Jenkins", "Perry", "Powell", "Long", "Patterson", "Hughes",
    "Flores", "Washington", "Butler", "Simmons", "Foster", "Bryant", "Alexander", "Russell", "Griffin", "Diaz",
    "Hayes", "Myers", "Ford", "Hamilton", "Graham", "Sullivan", "Wallace", "Woods", "Cole", "West", "Jordan",
    "Owens", "Reynolds", "Fisher", "Ellis", "Harrison", "Gibson", "McDonald", "Cruz", "Marshall", "Ortiz",
    "Gomez", "Murray", "Freeman", "Wells", "Webb", "Simpson", "Stevens", "Tucker", "Porter", "Hunter", "Hicks",
    "Crawford", "Henry", "Boyd", "Mason", "Morales", "Kennedy", "Warren", "Dixon", "Ramos", "Reyes", "Burns",
    "Gordon", "Shaw", "Holmes", "Rice", "Robertson", "Hunt", "Black", "Daniels", "Palmer", "Mills", "Nichols",
    "Grant", "Knight", "Ferguson", "Rose", "Stone", "Hawkins", "Dunn", "Perkins", "Hudson", "Spencer", "Gardner",
    "Stephens", "Payne", "Pierce", "Berry", "Matthews", "Arnold", "Wagner", "Willis", "Ray", "Watkins", "Olson",
    "Carroll", "Duncan", "Snyder", "Hart", "Cunningham", "Bradley", "Lane", "Andrews", "Ruiz", "Harper", "Fox",
    "Riley", "Armstrong", "Carpenter", "Weaver", "Greene", "Lawrence", "Elliott", "Chavez", "Sims", "Austin",
    "Peters", "Kelley", "Franklin", "Lawson", "Fields", "Yamamoto", "Tanaka", "Suzuki", "Watanabe", "Ito",
    "Nakamura", "Kobayashi", "Kato", "Yoshida", "Yamada", "Schmidt", "Schneider", "Fischer", "Weber", "Meyer",
    "Becker", "Hoffmann", "Schulz", "Koch", "Bauer", "Richter", "Klein", "Wolf", "Neumann", "Zimmermann",
    "Braun", "Kruger", "Hartmann", "Lange", "Werner", "Krause", "Lehmann", "Andersson", "Johansson", "Karlsson",
    "Nilsson", "Eriksson", "Larsson", "Olsson", "Persson", "Hansen", "Jensen", "Nielsen", "Pedersen", "Rossi",
    "Russo", "Ferrari", "Esposito", "Bianchi", "Romano", "Garcia", "Martinez", "Rodriguez", "Lopez", "Hernandez",
    "Gonzalez", "Perez", "Sanchez", "Ramirez", "Torres", "Ivanov", "Smirnov", "Kuznetsov", "Popov", "Petrov",
    "Zhang", "Wang", "Li", "Liu", "Chen", "Yang", "Kowalski", "Nowak", "Wisniewski", "Xavier", "Xu", "Ximenez",
    "Zane", "Zeller", "Zimmer", "Zola", "Quinn", "Quintero", "Underwood", "Upton", "Vance", "Vega", "Ingram",
    "Irwin", "Oakley", "Ochoa", "Eastwood", "Ebert", "Downey", "Yates", "York",
)  # fmt: skip
GIVEN_MALE = (
    "John", "Robert", "Michael", "William", "David", "Richard", "Joseph", "Thomas", "Charles", "Christopher",
    "Daniel", "Matthew", "Anthony", "Mark", "Paul", "Steven", "Andrew", "Kenneth", "Joshua", "Kevin", "Brian",
    "George", "Edward", "Ronald", "Timothy", "Tim", "Jason", "Jeffrey", "Ryan", "Jacob", "Gary", "Nicholas", "Eric",
    "Jonathan", "Stephen", "Larry", "Justin", "Scott", "Brandon", "Benjamin", "Samuel", "Frank", "Gregory",
    "Raymond", "Alexander", "Patrick", "Jack", "Dennis", "Jerry", "Tyler", "Aaron", "Henry", "Adam", "Peter",
    "Hans", "Klaus", "Lars", "Anders", "Bert", "Albert", "Herbert", "Hiroshi", "Takeshi", "Kenji", "Yoshi",
    "Yoshio", "Yosuke", "Yuki", "Ivan", "Pierre", "Jean", "Marco", "Luca", "Carlos", "Juan", "Angelo", "Antonio",
    "Zack", "Xavier", "Bruce", "Tony", "Steve", "Clint",
)  # fmt: skip
GIVEN_FEMALE = (
    "Mary", "Patricia", "Jennifer", "Linda", "Elizabeth", "Barbara", "Susan", "Jessica", "Sarah", "Karen", "Nancy",
    "Lisa", "Betty", "Margaret", "Sandra", "Ashley", "Kimberly", "Emily", "Donna", "Michelle", "Dorothy", "Carol",
    "Amanda", "Melissa", "Deborah", "Stephanie", "Rebecca", "Sharon", "Laura", "Cynthia", "Kathleen", "Amy",
    "Angela", "Angelina", "Angelica", "Anna", "Anne", "Annie", "Andrea", "Ann", "Diana", "Julia", "Helen", "Emma",
    "Olivia", "Sophia", "Isabella", "Mia", "Charlotte", "Yoko", "Yoshiko", "Yoko", "Keiko", "Akiko", "Yumi",
    "Ingrid", "Greta", "Birgit", "Brigitte", "Bettina", "Zoe", "Xenia", "Maria", "Sofia", "Elena", "Natasha",
    "Claire", "Marie", "Sophie", "Giulia", "Carmen", "Lucia", "Rosa", "Bella",
)  # fmt: skip

CHARACTERS = (
    "Himself", "Herself", "Narrator", "Host", "Doctor", "Nurse", "Policeman", "Police Officer", "Mother", "Father",
    "Reporter", "Waitress", "Bartender", "Guard", "Detective", "Soldier", "Teacher", "Student", "Girl", "Boy",
    "Queen", "King", "Princess", "Prince", "Sherlock Holmes", "Dr. Watson", "Tony Stark", "Iron Man", "Batman",
    "Superman", "Spider-Man", "Bruce Wayne", "Peter Parker", "Clark Kent", "Freddy Krueger", "Jason Voorhees",
    "Wonder Woman", "Catwoman", "Snowman", "Fireman", "Mailman", "Businessman", "Old Man", "Young Man",
    "Man in Bar", "Bad Guy", "Dancer", "Singer", "Villager", "Vampire", "Zombie", "Alien", "Robot", "Witch",
    "Hero", "Monster", "Cop", "Agent", "Sheriff", "Priest",
)  # fmt: skip

COMPANY_SUFFIXES = (
    "Films", "Film", "Pictures", "Productions", "Entertainment", "Studios", "Television", "Media", "Distribution",
    "Home Video", "Film Produktion", "Filmproduktion", "Video", "Animation", "Releasing", "International",
)  # fmt: skip
FAMOUS_COMPANIES = {
    "Warner Bros.": "[us]", "Warner Home Video": "[us]", "Warner Bros. Television": "[us]",
    "Twentieth Century Fox Film Corporation": "[us]", "20th Century Fox Home Entertainment": "[us]",
    "Metro-Goldwyn-Mayer (MGM)": "[us]", "Universal Pictures": "[us]", "Paramount Pictures": "[us]",
    "Columbia Pictures Corporation": "[us]", "Walt Disney Pictures": "[us]", "DreamWorks Animation": "[us]",
    "DreamWorks SKG": "[us]", "Lionsgate": "[us]", "Lionsgate Films": "[us]", "Lionsgate Home Entertainment": "[us]",
    "YouTube": "[us]", "Pixar Animation Studios": "[us]", "Marvel Studios": "[us]",
    "Sony Pictures Entertainment": "[us]",
    "New Line Cinema": "[us]", "Toho Company": "[jp]", "Toei Animation": "[jp]", "Studio Ghibli": "[jp]",
    "Tokyo Movie Shinsha": "[jp]", "Constantin Film": "[de]", "UFA Filmproduktion": "[de]", "Gaumont": "[fr]",
    "Pathe": "[fr]", "BBC Films": "[gb]", "Film4": "[gb]", "Mosfilm": "[ru]", "Svensk Filmindustri": "[se]",
    "Nordisk Film": "[dk]", "Rai Cinema": "[it]", "Canal+": "[fr]", "Film Polski": "[pl]",
    "Moviehead Pictures": "[us]", "Severin Films": "[us]",
}  # fmt: skip


@dataclass(frozen=True)
class TitleFact:
    """What the real IMDB says about a famous title a JOB query names (by a literal or LIKE pattern).

    `companies` are (company name, company_type label, note) rows of movie_companies; `cast` are
    (person as "Surname, Given", gender, role, note, character) rows of cast_info.
    """

    title: str
    year: int
    genre: str
    country: str
    companies: tuple[tuple[str, str, str | None], ...] = ()
    rating: float | None = None
    budget: str | None = None
    cast: tuple[tuple[str, str, str, str | None, str], ...] = ()
    keywords: tuple[str, ...] = ()


# Keyed by the witness string of the JOB pattern that names the title ('Kung Fu Panda%' -> 'Kung Fu Panda').
# Facts from the public IMDB pages of these films; a pattern without an entry becomes a generic title.
TITLE_FACTS: dict[str, tuple[TitleFact, ...]] = {
    "Shrek 2": (
        TitleFact("Shrek 2", 2004, "Animation", "USA", (
            ("DreamWorks Animation", "production companies", None),
            ("DreamWorks SKG", "distributors", "(2004) (USA) (theatrical)"),
        ), cast=(
            ("Andrews, Julie", "f", "actress", "(voice)", "Queen"),
            ("Murphy, Eddie", "m", "actor", "(voice)", "Donkey"),
        ), keywords=("computer-animation", "sequel")),
    ),
    "Kung Fu Panda": (
        TitleFact("Kung Fu Panda", 2008, "Animation", "USA", (
            ("DreamWorks Animation", "production companies", None),
            ("Paramount Pictures", "distributors", "(2008) (USA) (theatrical)"),
            ("Paramount Pictures", "distributors", "(2008) (worldwide) (theatrical)"),
        ), cast=(
            ("Jolie, Angelina", "f", "actress", "(voice)", "Tigress"),
            ("Black, Jack", "m", "actor", "(voice)", "Po"),
        ), keywords=("martial-arts", "computer-animation", "hero")),
        TitleFact("Kung Fu Panda 2", 2011, "Animation", "USA", (
            ("DreamWorks Animation", "production companies", None),
            ("Paramount Pictures", "distributors", "(2011) (USA) (theatrical)"),
        ), cast=(
            ("Jolie, Angelina", "f", "actress", "(voice)", "Tigress"),
            ("Black, Jack", "m", "actor", "(voice)", "Po"),
        ), keywords=("martial-arts", "computer-animated-movie", "sequel")),
    ),
    "Saw": (
        TitleFact("Saw", 2004, "Horror", "USA", (
            ("Lionsgate", "production companies", None),
            ("Lionsgate", "distributors", "(2004) (USA) (theatrical)"),
            ("Lionsgate Home Entertainment", "distributors", "(2008) (USA) (Blu-ray)"),
        )),
        TitleFact("Saw II", 2005, "Horror", "USA", (
            ("Lionsgate Films", "distributors", "(2005) (USA) (theatrical)"),
            ("Lionsgate Home Entertainment", "distributors", "(2008) (USA) (Blu-ray)"),
        )),
    ),
    "Freddy": (
        TitleFact("Freddy vs. Jason", 2003, "Horror", "USA", (
            ("New Line Cinema", "production companies", None),
            ("New Line Cinema", "distributors", "(2003) (USA) (theatrical)"),
        )),
    ),
    "Jason": (
        TitleFact("Jason X", 2001, "Horror", "USA", (
            ("New Line Cinema", "distributors", "(2002) (USA) (theatrical)"),
        )),
    ),
    "Birdemic": (
        TitleFact("Birdemic: Shock and Terror", 2010, "Horror", "USA", (
            ("Moviehead Pictures", "production companies", None),
            ("Severin Films", "distributors", "(2010) (USA) (DVD)"),
        ), rating=1.8, budget="$10,000"),
    ),
    "One Piece": (
        TitleFact("One Piece: Episode of Alabaster - Sabaku no Oujo to Kaizoku Tachi", 2007, "Animation", "Japan", (
            ("Toei Animation", "production companies", None),
            ("Toei Animation", "distributors", "(2007) (Japan) (theatrical)"),
        )),
    ),
    "Dragon Ball Z": (
        TitleFact("Dragon Ball Z: Kami to Kami", 2013, "Animation", "Japan", (
            ("Toei Animation", "production companies", None),
            ("Toei Animation", "distributors", "(2013) (Japan) (theatrical)"),
        )),
    ),
}  # fmt: skip

_MARVEL = (("Marvel Studios", "production companies", None), ("Paramount Pictures", "distributors", None))

# Famous people a JOB pattern names ('%Downey%Robert%'), keyed by the pattern's witness, with titles they are in.
PERSON_FACTS: dict[str, tuple[TitleFact, ...]] = {
    "Downey Robert": tuple(
        TitleFact(title, year, "Action", "USA", _MARVEL,
                  cast=(("Downey Jr., Robert", "m", "actor", None, "Tony Stark"),),
                  keywords=("marvel-cinematic-universe", "superhero", "based-on-comic", "sequel"))
        for title, year in (("Iron Man", 2008), ("Iron Man 2", 2010), ("The Avengers", 2012), ("Iron Man 3", 2013),
                            ("Avengers: Age of Ultron", 2015))
    ),
}  # fmt: skip
